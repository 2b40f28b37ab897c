"""Helpers shared by the benchmark scripts: CPU pinning, peak memory, output."""

from __future__ import annotations

import json
import os
import resource
import statistics
import time


def pin_cores(argv, default: int = 1) -> int:
    """Restrict this process to `--cores N` CPUs (default `default`) before JAX starts its
    thread pool, which sizes itself from the affinity mask. Warp's CPU kernels and MuJoCo's
    step run on one thread; JAX's CPU runtime runs the independent kernels of a step on
    several, which for a cloth step's many small kernels costs more than it gains (128²
    Warp scene: 109 ms/frame on 2 cores, 49 ms on one, measured here)."""
    n = int(argv[argv.index("--cores") + 1]) if "--cores" in argv else default
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:max(n, 1)]))
    return n


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def timed(fn, repeat: int):
    """Run `fn()` once (compiling) and `repeat` more times: (output, median warm seconds,
    compile seconds = first call minus a warm one)."""
    import jax  # not at import time: `pin_cores` must run before JAX starts

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    warm = statistics.median(runs)
    return out, warm, max(first - warm, 0.0)


def emit(record: dict, as_json: bool = True) -> None:
    """Print a record as one JSON line, or as aligned `name value` lines."""
    if as_json:
        print(json.dumps(record), flush=True)
        return
    for k, v in record.items():
        print(f"{k:32} {v:.4g}" if isinstance(v, float) else f"{k:32} {v}", flush=True)
