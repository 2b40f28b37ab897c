"""Custom sweep scenes for tests/test_sweep.py (imported by name in worker processes)."""

import os
import signal
from pathlib import Path

from clothjax import lab


def crash_once(fabric, marker: str, crash_length: float, **options):
    """A cantilever whose worker process dies (SIGKILL) the first time it is asked for the
    strip of length `crash_length` (a marker file remembers that it did): a worker lost
    mid-task, as an out-of-memory kill would do it."""
    if abs(options["length"] - crash_length) < 1e-12 and not Path(marker).exists():
        Path(marker).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return lab.cantilever(fabric, **options)


def failing(fabric, **options):
    """A scene that always fails, as a diverged drape would."""
    raise RuntimeError("settle diverged (NaN positions): check that the fabric parameters are finite")


def gated(fabric, gate: str, open_length: float, **options):
    """A cantilever that, for strips longer than `open_length`, first waits until the file
    `gate` exists: a sweep killed while they wait has finished exactly the others, however
    fast the tasks run once compiled."""
    import time

    while options["length"] > open_length and not Path(gate).exists():
        time.sleep(0.05)
    return lab.cantilever(fabric, **options)
