"""Running a sweep into its results file, resumably; reading and exporting the results."""

from __future__ import annotations

import csv
import os
import sys
import time
from pathlib import Path

import h5py
import numpy as np

from ..drape import atomic_path
from . import store
from .engine import AbstractEngine, LocalEngine
from .spec import Spec, SpecError

FLUSH_SECONDS = 10.0
"""How often finished tasks are merged from the journal into the HDF5 file, s."""


class Progress:
    """`done/total, failed, rate, ETA` on stderr, at most twice a second."""

    def __init__(self, total: int, already: int, stream=sys.stderr):
        self.total, self.already, self.stream = total, already, stream
        self.start, self.last, self.done, self.failed = time.perf_counter(), 0.0, 0, 0
        self.first = None

    def __call__(self, result: dict, final: bool = False) -> None:
        now = time.perf_counter()
        if result is not None:
            self.done += 1
            self.failed += result["status"] == "failed"
            self.first = now if self.first is None else self.first
        if not final and now - self.last < 0.5:
            return
        self.last = now
        elapsed = now - self.start
        left = self.total - self.already - self.done
        # the rate after the first result: the first ones also waited for the workers' compiles
        per_task = (now - self.first) / (self.done - 1) if self.done > 1 else elapsed
        eta = f", ETA {_duration(per_task * left)}" if self.done and left else ""
        failed = f", {self.failed} failed" if self.failed else ""
        print(f"\r  {self.already + self.done}/{self.total} tasks{failed}, {_duration(elapsed)} elapsed{eta}   ",
              end="\n" if final else "", file=self.stream, flush=True)


def _duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def run_sweep(spec: Spec, out: str | os.PathLike, engine: AbstractEngine | None = None, *,
              retry_failed: bool = False, flush_seconds: float = FLUSH_SECONDS, progress: bool = True) -> dict:
    """Run (or resume) `spec` into the results file `out` (see `store` for the layout).

    A new file is created with every task pending; an existing one must have been written
    for the same spec (else `SpecError`), and only its pending tasks run (with
    `retry_failed`, its failed ones too). Finished tasks are kept however the run ends.

    Returns {"tasks", "done", "failed", "ran", "seconds"}.
    """
    out = Path(out)
    if not out.parent.is_dir():
        raise SpecError(f"output folder {out.parent} does not exist")
    engine = LocalEngine() if engine is None else engine
    if out.exists():
        store.check_same(out, spec)
        store.merge(out)
    else:
        store.create(out, spec)
    state = store.status(out)
    todo = np.flatnonzero((state == store.PENDING) | (retry_failed & (state == store.FAILED))).tolist()
    show = Progress(len(spec), len(spec) - len(todo)) if progress else None
    start = last_flush = time.perf_counter()
    try:
        for result in engine.results(spec.text, todo):
            store.write_journal(out, result)
            if show:
                show(result)
            if time.perf_counter() - last_flush > flush_seconds:
                store.merge(out)
                last_flush = time.perf_counter()
    finally:
        store.merge(out)
        if show:
            show(None, final=True)
    state = store.status(out)
    return {"tasks": len(spec), "done": int(np.sum(state == store.DONE)), "failed": int(np.sum(state == store.FAILED)),
            "ran": len(todo), "seconds": time.perf_counter() - start}


def read_results(path: str | os.PathLike) -> dict:
    """A results file as plain arrays: {"parameters": {...}, "results": {...}, "status",
    "error", "time_s", "worker", "attrs"} (journal not included: run or resume merges it)."""
    path = Path(path)
    spec = store.open_spec(path)
    with h5py.File(path, "r") as f:
        def read(ds):
            a = ds[()]
            return a.astype(str) if a.dtype.kind in "OS" else a

        # in the spec's order (HDF5 lists a group's members alphabetically)
        return {"parameters": {k: read(f["parameters"][k]) for k in spec.names},
                "results": {k: read(f["results"][k]) for k in spec.outputs if k in f["results"]},
                **{k: read(f[k]) for k in ("status", "error", "time_s", "worker")},
                "attrs": dict(f.attrs)}


def export_csv(path: str | os.PathLike, csv_path: str | os.PathLike | None = None) -> Path:
    """The results file as CSV, one row per task (task order): index, the varied parameters,
    the scalar outputs (an output named like a parameter, e.g. a cantilever's measured
    bending_length, is headed measured_<name>), status, error, time_s. Array outputs
    (shadow profiles, positions) stay in the HDF5 file. Written to a temporary name, then
    renamed."""
    path = Path(path)
    csv_path = path.with_suffix(".csv") if csv_path is None else Path(csv_path)
    r = read_results(path)
    scalars = {k: v for k, v in r["results"].items() if v.ndim == 1}
    headings = [f"measured_{k}" if k in r["parameters"] else k for k in scalars]
    names = ["index", *r["parameters"], *headings, "status", "error", "time_s"]
    labels = {store.PENDING: "pending", store.DONE: "done", store.FAILED: "failed"}
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(len(r["status"])):
            done = r["status"][i] == store.DONE
            w.writerow([i, *(v[i] for v in r["parameters"].values()),
                        *((v[i] if done else "") for v in scalars.values()),
                        labels[int(r["status"][i])], r["error"][i], r["time_s"][i]])
    return csv_path
