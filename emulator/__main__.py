"""`python -m emulator` / `inerve-emulator`: serve emulated arm controllers until signalled."""

from __future__ import annotations

import os

# Before numpy loads: the firmware's 7-element algebra gains nothing from BLAS threads, and
# their spinning costs the 500 Hz loop (measured: a small dlqr 10-20x slower with them).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import asyncio
import logging
import signal
import sys

from protocol.settings import EXIT_USAGE, ConfigError

from .config import DaemonConfig, load
from .io.logs import configure_logging


async def serve(config: DaemonConfig) -> None:
    from .io.daemon import Daemon  # here, not above: a refused setting answers before MuJoCo loads

    daemon = Daemon(config)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):  # before "serving" is logged: a supervisor
        loop.add_signal_handler(sig, stop.set)  # may signal as soon as it reads that line
    await daemon.start()
    await stop.wait()
    logging.getLogger("emulator").info("stopping", extra={"event": "stop"})
    await daemon.stop()


def main(argv: list[str] | None = None) -> int:
    try:
        config = load(argv)
    except ConfigError as exc:  # before anything starts: one line, the usage status
        print(f"inerve-emulator: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    configure_logging(config.log_level, config.log_format)
    try:
        asyncio.run(serve(config))
    except OSError as exc:
        reason = exc.strerror or exc
        logging.getLogger("emulator").error("cannot serve: %s", reason, extra={"event": "bind"})
        return 2
    except KeyboardInterrupt:
        pass  # a second SIGINT while the loop closes: the stop was already clean
    finally:
        # Stopped: a SIGINT from now on (a supervisor's second) must not turn a clean exit
        # into a death by signal.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
