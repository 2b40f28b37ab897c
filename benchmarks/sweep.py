"""Sweeps on all cores: throughput against one warm settle, kills and resumes, Dask vs local.
JSON, one object per line.

    python benchmarks/sweep.py throughput --tasks 1000        # the 1,000-fabric Cusick sweep
    python benchmarks/sweep.py kill --tasks 48 --kills 3      # SIGKILL at 3 random points, resume
    python benchmarks/sweep.py engines --tasks 100            # local vs a local 2-worker Dask cluster
    python benchmarks/sweep.py batch --tasks 100 --singles 3  # 100 batch fits, both engines, vs single fits

Each sweep is a Cusick drape (30 cm on 18 cm, default 6 mm mesh, seed 0) over a grid of
bending length (1–4 cm, log) × density (0.05–0.35 kg/m²), run by the `clothjax sweep`
command in a new process, so its time includes starting the workers and their compiles.

`throughput`: the sweep's wall time against N × one warm settle ÷ cores. The warm settle
is timed in this process (all cores' threads, the median of five fabrics of the grid
after a first, compiling one) before and after the sweep, and the bound takes their mean,
because the machine's speed drifts. The sweeps run on an empty compiled-program cache (a
new `CLOTHJAX_CACHE` in the benchmark's temporary folder; this process keeps none), so
their times include the workers' compiles. The issue's goal: within 1.2×.

`kill`: an uninterrupted sweep, then the same sweep SIGKILLed (with its workers) at
`--kills` random moments and rerun each time, then run to the end: every result equal to
the uninterrupted run's bit for bit, and no task recorded done is run again.

`engines`: the same sweep on `--engine local` and `--engine dask` (a local cluster of one
worker per core on loopback): both wall times and whether every result is equal.

`batch`: a CSV of N fabrics (cotton-like: bending lengths 1.5–3 cm warp, 0.8× weft,
densities 0.1–0.3 kg/m²), each row a fit of bend_warp and bend_weft to its two bending
lengths (`clothjax fit cantilever --bending-length CW,CF`), run by `clothjax fit --batch`
on both engines; whether every row equals between them, and for `--singles` rows the
largest relative difference from the same fit run alone by `clothjax fit`.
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


def sweep_env(cache: str = "sweep") -> dict:
    """The environment of a clothjax command: the compiled-program cache called `cache`
    (one per engine compared, so neither loads what the other compiled)."""
    return {**os.environ, "CLOTHJAX_CACHE": str(Path(os.environ["CLOTHJAX_SWEEP_CACHE"]) / cache)}


def run(spec: Path, out: Path, *extra, cache: str = "sweep") -> float:
    t = time.perf_counter()
    proc = subprocess.run(command(spec, out, *extra), capture_output=True, text=True, env=sweep_env(cache))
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
    cores = os.cpu_count() or 1
    before, first = warm_settle(spec)
    wall = run(spec, folder / "t.h5", "--engine", args.engine)
    after, _ = warm_settle(spec)
    warm = (before + after) / 2
    r = results(folder / "t.h5")
    bound = len(r["status"]) * warm / cores
    return {"bench": "sweep_throughput", "tasks": len(r["status"]), "engine": args.engine, "cores": cores,
            "resolution": args.resolution, "wall_s": round(wall, 1), "warm_settle_s": round(warm, 3),
            "warm_settle_before_after_s": [round(before, 3), round(after, 3)],
            "first_settle_s": round(first, 1), "ideal_s": round(bound, 1), "ratio": round(wall / bound, 3),
            "median_task_s": round(float(np.nanmedian(r["time_s"])), 3),
            "done": int((r["status"] == 1).sum()), "failed": int((r["status"] == 2).sum())}


def kill(args, folder: Path) -> dict:
    from clothjax.sweep import store

    spec = grid_spec(folder, args.tasks, args.resolution)
    reference = run(spec, folder / "ref.h5")
    n_tasks = len(store.status(folder / "ref.h5"))
    out = folder / "k.h5"
    rng = random.Random(args.seed)
    events = []
    for _ in range(args.kills):
        proc = subprocess.Popen(command(spec, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True, env=sweep_env())
        before = int((store.status(out) == store.DONE).sum()) if out.exists() else 0
        # a moment within what is left of the work (the reference compiled; these runs load)
        time.sleep(rng.uniform(0.1, 0.6) * reference * (1 - before / n_tasks))
        alive = proc.poll() is None
        if alive:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        after = int((store.status(out) == store.DONE).sum()) if out.exists() else 0
        events.append({"done_before": before, "done_at_kill": after, "killed_while_running": alive})
    proc = subprocess.run(command(spec, out), capture_output=True, text=True, env=sweep_env())
    ran = int(proc.stdout.split(" ran ")[1].split()[0]) if " ran " in proc.stdout else None
    n = len(store.status(out))
    # a task recorded done is never run again: the last run runs exactly the others
    return {"bench": "sweep_kill", "tasks": n, "kills": events, "final_run_ran": ran,
            "final_run_expected": n - events[-1]["done_at_kill"], "identical": equal(folder / "ref.h5", out),
            "reference_s": round(reference, 1)}


def engines(args, folder: Path) -> dict:
    spec = grid_spec(folder, args.tasks, args.resolution)
    local = run(spec, folder / "local.h5", "--engine", "local", cache="local")
    dask = run(spec, folder / "dask.h5", "--engine", "dask", cache="dask")
    median = {k: round(float(np.nanmedian(results(folder / f"{k}.h5")["time_s"])), 3) for k in ("local", "dask")}
    return {"bench": "sweep_engines", "tasks": args.tasks, "local_s": round(local, 1), "dask_s": round(dask, 1),
            "dask_over_local": round(dask / local, 3), "median_task_s": median,
            "identical": equal(folder / "local.h5", folder / "dask.h5")}


def batch_csv(folder: Path, tasks: int) -> Path:
    rng = np.random.default_rng(0)
    c_warp = rng.uniform(0.015, 0.03, tasks)
    rho = rng.uniform(0.1, 0.3, tasks)
    path = folder / "lab.csv"
    lines = ["name,scene,bending_length,free,fabric,density"]
    lines += [f'f{i:03d},cantilever,"{c:.4f},{0.8 * c:.4f}","bend_warp,bend_weft",cotton,{r:.3f}'
              for i, (c, r) in enumerate(zip(c_warp, rho))]
    path.write_text("\n".join(lines) + "\n")
    return path


def batch(args, folder: Path) -> dict:
    import h5py

    from fitting.batch import OUTPUTS

    table = batch_csv(folder, args.tasks)
    walls, files = {}, {}
    for engine in ("local", "dask"):
        files[engine] = folder / f"fits-{engine}.h5"
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "clothjax.cli", "fit", "--batch", str(table), "--out",
                               str(files[engine]), "--engine", engine], capture_output=True, text=True,
                              env=sweep_env(engine))
        if proc.returncode != 0:
            raise SystemExit(f"batch fit failed: {proc.stderr.strip().splitlines()[-1]}")
        walls[engine] = time.perf_counter() - t
    a, b = results(files["local"]), results(files["dask"])
    worst = 0.0
    rows = np.linspace(0, args.tasks - 1, args.singles).round().astype(int) if args.singles else []
    for i in rows:
        c = a["parameters"]["bending_length"][i]
        out = folder / f"single-{i}.h5"
        subprocess.run([sys.executable, "-m", "clothjax.cli", "fit", "cantilever", "--bending-length", c,
                        "--free", "bend_warp,bend_weft", "--fabric", "cotton", "--density",
                        str(a["parameters"]["density"][i]), "--out", str(out)], capture_output=True, check=False,
                       env=sweep_env())
        with h5py.File(out) as f:
            for name in ("bend_warp_N_m", "bend_weft_N_m"):
                worst = max(worst, abs(a["results"][name][i] / f.attrs[f"fabric/{name}"] - 1))
            for grain in ("warp", "weft"):
                worst = max(worst, abs(a["results"][f"bend_{grain}_N_m_stderr"][i] / f[f"stderr/bend_{grain}"][()] - 1))
    return {"bench": "batch_fits", "tasks": args.tasks, "local_s": round(walls["local"], 1),
            "dask_s": round(walls["dask"], 1), "done": {k: int((r["status"] == 1).sum()) for k, r in (("local", a), ("dask", b))},
            "converged": int(a["results"]["converged"].sum()),
            "engines_identical": all(np.array_equal(a["results"][k], b["results"][k], equal_nan=True) for k in OUTPUTS),
            "singles": len(rows), "largest_relative_difference_from_single_fits": worst}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["throughput", "kill", "engines", "batch"])
    p.add_argument("--tasks", type=int, default=100)
    p.add_argument("--resolution", type=float, help="Cusick mesh spacing, m (default: the lab's 6 mm)")
    p.add_argument("--engine", choices=["local", "dask"], default="local")
    p.add_argument("--kills", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--singles", type=int, default=3, help="batch: rows also fitted alone by `clothjax fit`")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        # the sweeps start with no compiled programs (their times include compiling), and
        # this process, which imports clothjax only after this, stores none for them
        os.environ["CLOTHJAX_CACHE"] = "off"
        os.environ["CLOTHJAX_SWEEP_CACHE"] = str(Path(d) / "compiled")  # + one folder per engine
        record = {"throughput": throughput, "kill": kill, "engines": engines, "batch": batch}[args.what](args, Path(d))
    print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
