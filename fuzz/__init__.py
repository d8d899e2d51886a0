"""Fuzzing of every `protocol` decoder and of the lab parser.

* `fuzz.targets` — one pure function per decoder: bytes in; a `ProtocolError` is the decoder's
  legitimate refusal, anything else (or a broken round trip) is a bug.
* `python -m fuzz.atheris_main TARGET [libFuzzer flags] [CORPUS_DIR…]` — coverage-guided
  (atheris / libFuzzer) on one target; `fuzz.runner.run_atheris` drives it and parses the result.
* `fuzz.engine` — a seeded, dependency-free mutational fuzzer over the same targets (the fast
  tests use it beside atheris; it is the fallback where atheris has no wheel).
* `fuzz.mutate` — the mutations (bit flips, truncation, extension, insertion, float and length
  prefix corruption) shared with the black-box fuzzer of the live daemon in `soak.blackbox`.
* `fuzz/corpus/TARGET/` — seeds cut from the vendor driver's captures (`python -m fuzz.seeds`).
"""
