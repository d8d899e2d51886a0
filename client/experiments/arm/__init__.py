"""`arm hover|track|payload|delay`: the coupled arm over the socket.

The client reads the arm's description from the controller, builds the model with
`protocol.model`'s builder and a payload it is told, linearises about the hover q*, and runs
the controllers of `client.arm` through the emulator's UDP interface:

* `hover` — hold q* against a 1 N·m step on the shoulder: the 6×12 LQR, the six per-joint PD
  loops tuned by the same Bryson rule, and the vendor's position mode.
* `track` — follow a quintic joint move: the hover LQR as a tracker, the same gain with the
  trajectory's inverse-dynamics feed-forward, the time-varying LQR, the PD loops with that
  feed-forward, and the vendor's position mode streamed the same reference.
* `payload` — the plant's payload jumps 0.2 → 0.5 kg mid-run (the lab's `payload` op): the
  stale LQR (gain and τ* for 0.2 kg), the recomputed one (told 0.5 kg at the change), and the
  vendor loop; the same reference step before and after the change times the settling.
* `delay` — each controller's critical input delay, from the delayed closed loop and measured
  by raising the command delay (the emulator's uplink, or the host's FIFO) until the loop
  stops holding.

`track` and `delay` run on a real arm (`--target hardware`); `hover` and `payload` need the
emulator's lab ops and refuse there. One module per experiment; `cli` is the command line.

Every run starts the same way: on the emulator the lab resets the arm (at rest on its stops)
and sets the plant's payload; on a real arm nothing is reset; then the vendor's position mode
carries it from where it is to the start pose on a quintic; then the
joints switch to the controller's mode (the gripper stays in position mode, held). The hover's
1 N·m step comes from the lab's `disturbance` op (a torque on the physics the firmware does not
see); the delay experiment's kick is added client-side (see `client.arm.controllers`), labelled
so in its table.
"""

from __future__ import annotations

from .cli import EXPERIMENTS, HARDWARE_CAPABLE, add_parser, format_table, main, parser, run
from .common import SUBCOMMANDS, ArmSettings, Context
from .delay import run_delay
from .hover import run_hover
from .payload import run_payload
from .track import run_track

__all__ = [
    "EXPERIMENTS",
    "HARDWARE_CAPABLE",
    "SUBCOMMANDS",
    "ArmSettings",
    "Context",
    "add_parser",
    "format_table",
    "main",
    "parser",
    "run",
    "run_delay",
    "run_hover",
    "run_payload",
    "run_track",
]
