"""One harness for the tests, the benchmarks, the soak and the scripts: the emulator as a
process (`process`), its addresses and ports (`hostio.ports`)."""
