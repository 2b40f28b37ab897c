"""Sweeps on all cores: throughput against one warm settle, kills and resumes, Dask vs local.
JSON, one object per line.

    python benchmarks/sweep.py throughput --tasks 1000        # the 1,000-fabric Cusick sweep
    python benchmarks/sweep.py kill --tasks 48 --kills 3      # SIGKILL at 3 random points, resume
    python benchmarks/sweep.py engines --tasks 100            # local vs a local 2-worker Dask cluster

Each sweep is a Cusick drape (30 cm on 18 cm, default 6 mm mesh, seed 0) over a grid of
bending length (1–4 cm, log) × density (0.05–0.35 kg/m²), run by the `clothjax sweep`
command in a new process, so its time includes starting the workers and their compiles.

`throughput`: the sweep's wall time against N × one warm settle ÷ cores, the warm settle
timed in this process (all cores' threads, the median of five fabrics of the grid after a
first, compiling one). The issue's goal: within 1.2×.

`kill`: an uninterrupted sweep, then the same sweep SIGKILLed (with its workers) at
`--kills` random moments and rerun each time, then run to the end: every result equal to
the uninterrupted run's bit for bit, and no task recorded done is run again.

`engines`: the same sweep on `--engine local` and `--engine dask` (a local cluster of one
worker per core on loopback): both wall times and whether every result is equal.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def grid_spec(folder: Path, tasks: int, resolution: float | None) -> Path:
    """A bending length × density grid of about `tasks` Cusick drapes (the next whole grid)."""
    n_c = math.ceil(math.sqrt(tasks))
    n_rho = math.ceil(tasks / n_c)
    fixed = "" if resolution is None else f"resolution = {resolution}\n"
    path = folder / f"grid-{tasks}.toml"
    path.write_text(f'scene = "cusick"\noutputs = ["drape_coefficient", "node_count", "steps"]\n'
                    f"[fixed]\n{fixed}[axes]\n"
                    f"bending_length = {{ log = [0.01, 0.04], num = {n_c} }}\n"
                    f"density = {{ linear = [0.05, 0.35], num = {n_rho} }}\n")
    return path


def command(spec: Path, out: Path, *extra) -> list[str]:
    return [sys.executable, "-m", "clothjax.cli", "sweep", str(spec), "--out", str(out), *extra]


def run(spec: Path, out: Path, *extra) -> float:
    t = time.perf_counter()
    proc = subprocess.run(command(spec, out, *extra), capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"sweep failed: {proc.stderr.strip().splitlines()[-1]}")
    return time.perf_counter() - t


def results(path: Path) -> dict:
    from clothjax.sweep import read_results

    return read_results(path)


def equal(a: Path, b: Path) -> bool:
    ra, rb = results(a), results(b)
    return all(np.array_equal(ra["results"][k], rb["results"][k], equal_nan=True) for k in ra["results"]) and \
        np.array_equal(ra["status"], rb["status"])


def warm_settle(spec: Path, repeat: int = 5) -> tuple[float, float]:
    """(median warm seconds, first call's seconds) of this process's `lab.cusick` on tasks
    spread over the grid."""
    from clothjax import lab, sweep

    s = sweep.load(spec)
    picks = np.linspace(0, len(s) - 1, repeat + 1).round().astype(int)
    times = []
    for i in picks:
        p = s.task(int(i))
        t = time.perf_counter()
        lab.cusick(sweep.task_fabric(p), resolution=p.get("resolution"), throw=False).positions.block_until_ready()
        times.append(time.perf_counter() - t)
    return statistics.median(times[1:]), times[0]


def throughput(args, folder: Path) -> dict:
    spec = grid_spec(folder, args.tasks, args.resolution)
    warm, first = warm_settle(spec)
    cores = os.cpu_count() or 1
    wall = run(spec, folder / "t.h5", "--engine", args.engine)
    r = results(folder / "t.h5")
    bound = len(r["status"]) * warm / cores
    return {"bench": "sweep_throughput", "tasks": len(r["status"]), "engine": args.engine, "cores": cores,
            "resolution": args.resolution, "wall_s": round(wall, 1), "warm_settle_s": round(warm, 3),
            "first_settle_s": round(first, 1), "ideal_s": round(bound, 1), "ratio": round(wall / bound, 3),
            "median_task_s": round(float(np.nanmedian(r["time_s"])), 3),
            "done": int((r["status"] == 1).sum()), "failed": int((r["status"] == 2).sum())}


def kill(args, folder: Path) -> dict:
    from clothjax.sweep import store

    spec = grid_spec(folder, args.tasks, args.resolution)
    reference = run(spec, folder / "ref.h5")
    out = folder / "k.h5"
    rng = random.Random(args.seed)
    events = []
    for _ in range(args.kills):
        proc = subprocess.Popen(command(spec, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True)
        before = int((store.status(out) == store.DONE).sum()) if out.exists() else 0
        time.sleep(rng.uniform(0.1, 0.6) * reference)
        alive = proc.poll() is None
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        after = int((store.status(out) == store.DONE).sum()) if out.exists() else 0
        events.append({"done_before": before, "done_at_kill": after, "killed_while_running": alive})
    proc = subprocess.run(command(spec, out), capture_output=True, text=True)
    ran = int(proc.stdout.split(" ran ")[1].split()[0]) if " ran " in proc.stdout else None
    n = len(store.status(out))
    # a task recorded done is never run again: the last run runs exactly the others
    return {"bench": "sweep_kill", "tasks": n, "kills": events, "final_run_ran": ran,
            "final_run_expected": n - events[-1]["done_at_kill"], "identical": equal(folder / "ref.h5", out),
            "reference_s": round(reference, 1)}


def engines(args, folder: Path) -> dict:
    spec = grid_spec(folder, args.tasks, args.resolution)
    local = run(spec, folder / "local.h5", "--engine", "local")
    dask = run(spec, folder / "dask.h5", "--engine", "dask")
    median = {k: round(float(np.nanmedian(results(folder / f"{k}.h5")["time_s"])), 3) for k in ("local", "dask")}
    return {"bench": "sweep_engines", "tasks": args.tasks, "local_s": round(local, 1), "dask_s": round(dask, 1),
            "dask_over_local": round(dask / local, 3), "median_task_s": median,
            "identical": equal(folder / "local.h5", folder / "dask.h5")}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["throughput", "kill", "engines"])
    p.add_argument("--tasks", type=int, default=100)
    p.add_argument("--resolution", type=float, help="Cusick mesh spacing, m (default: the lab's 6 mm)")
    p.add_argument("--engine", choices=["local", "dask"], default="local")
    p.add_argument("--kills", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        record = {"throughput": throughput, "kill": kill, "engines": engines}[args.what](args, Path(d))
    print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
