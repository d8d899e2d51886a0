"""Hardening soak: `python -m soak` runs the long versions and prints one table.

The pieces are importable, so `tests/hardening/` runs the same code with small counts:
`soak.daemon` (subprocess emulators, via the interop harness), `soak.blackbox` (mutated
captures to a live daemon over TCP, UDP and the lab), `soak.flood` (floods and spoofing while
a legitimate host loop regulates the arm), `soak.faults` (kills, restarts, lab token rules,
disk full) and `soak.reconnect` (the client-side reconnect helper `client/` lacks).
"""
