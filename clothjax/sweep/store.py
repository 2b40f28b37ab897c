"""A sweep's results file: HDF5, rows by task index, kept whole however the run ends.

Layout (readable with h5py alone; row i is task i of the spec, whatever order the tasks
finished in):

    /                       attrs: format, spec (its canonical JSON), spec_sha256, scene,
                            n_tasks, clothjax_version, jax_version, python, platform,
                            hostname, cpu_count, created (UTC, ISO 8601)
    /parameters/<name>      (n,) each varied parameter's value per task (int64, float64 or string)
    /results/<output>       (n,) or (n, ...) per task: float64 (NaN until done) or int64
                            (node_count, steps: -1 until done)
    /status                 (n,) int8: 0 pending, 1 done, 2 failed
    /error                  (n,) string: the failure's one line ("" otherwise)
    /time_s                 (n,) float64: the task's wall time in its worker, s
    /worker                 (n,) string: host:pid that ran it
    /drapes/<i>/positions   full positions (when the spec's outputs name "positions":
                            meshes may differ between tasks), with /drapes/<i>/faces

Finished tasks first go to a journal beside the file (`<file>.journal/task-<i>.npz`, each
written to a temporary name and renamed, so one is whole or absent). The journal is
merged into a copy of the HDF5 file, which then replaces it by rename, every
`flush_seconds` and at the end: a run killed at any moment leaves a whole HDF5 file and a
journal of whole tasks, and loses only the tasks that were running. Resuming merges the
journal first.
"""

from __future__ import annotations

import datetime
import os
import platform
import shutil
import socket
from pathlib import Path

import h5py
import numpy as np

from ..drape import atomic_path
from .spec import Spec, SpecError, from_json
from .tasks import INTEGER_OUTPUTS

FORMAT = "clothjax-sweep/1"
PENDING, DONE, FAILED = 0, 1, 2
STATUS = {"done": DONE, "failed": FAILED}


def journal_folder(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


def _string_array(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype())


def create(path: Path, spec: Spec) -> None:
    """A new results file for `spec`: every task pending."""
    import jax

    from .. import __version__

    n = len(spec)
    if _journal(path):  # its tasks may be of another spec: never mix them in
        raise SpecError(f"{journal_folder(path)} holds finished tasks of an earlier run whose {path.name} is gone: "
                        "delete the folder to start over")

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs.update({
                "format": FORMAT, "spec": spec.text, "spec_sha256": spec.sha256, "scene": spec.scene,
                "n_tasks": n, "clothjax_version": __version__, "jax_version": jax.__version__,
                "python": platform.python_version(), "platform": platform.platform(),
                "hostname": socket.gethostname(), "cpu_count": os.cpu_count() or 1,
                "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            })
            params = f.create_group("parameters")
            for name, values in spec.columns().items():
                if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
                    params[name] = np.asarray(values, dtype=np.int64)
                elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
                    params[name] = np.asarray(values, dtype=float)
                else:
                    params[name] = _string_array(values)
            f["status"] = np.zeros(n, np.int8)
            f["error"] = _string_array([""] * n)
            f["time_s"] = np.full(n, np.nan)
            f["worker"] = _string_array([""] * n)
            f.create_group("results")
            f.create_group("drapes")


def open_spec(path: Path) -> Spec:
    """The spec a results file was written for."""
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise SpecError(f"{path} is not a clothjax sweep results file")
            return from_json(str(f.attrs["spec"]))
    except OSError as e:
        raise SpecError(f"{path} is not a readable HDF5 file ({e})") from None


def check_same(path: Path, spec: Spec) -> None:
    """Refuse to resume a file written for another spec."""
    old = open_spec(path)
    if old.sha256 != spec.sha256:
        raise SpecError(f"{path} holds the results of a different spec (the spec has changed since): "
                        f"use another --out, or delete {path} and {journal_folder(path).name}/ to start over")


def write_journal(path: Path, result: dict) -> None:
    """One finished task into the journal (whole or not at all)."""
    folder = journal_folder(path)
    folder.mkdir(exist_ok=True)
    i = result["index"]
    arrays = {f"out:{k}": np.asarray(v) for k, v in result["outputs"].items()}
    with atomic_path(folder / f"task-{i:08d}.npz") as tmp, open(tmp, "wb") as f:
        np.savez(f, index=i, status=STATUS[result["status"]], error=result["error"], time_s=result["time_s"],
                 worker=result["worker"], **arrays)


def _journal(path: Path) -> list[Path]:
    folder = journal_folder(path)
    return sorted(folder.glob("task-*.npz")) if folder.is_dir() else []


def journaled(path: Path) -> set[int]:
    return {int(p.stem.split("-")[1]) for p in _journal(path)}


def _store_output(f: h5py.File, name: str, i: int, value: np.ndarray) -> None:
    n = f.attrs["n_tasks"]
    if name in ("positions", "faces"):
        g = f["drapes"].require_group(str(i))
        if name in g:
            del g[name]
        g[name] = value
        return
    results = f["results"]
    if name not in results:
        dtype, fill = (np.int64, -1) if name in INTEGER_OUTPUTS else (np.float64, np.nan)
        results.create_dataset(name, shape=(n, *value.shape), dtype=dtype, fillvalue=fill)
    results[name][i] = value


def merge(path: Path) -> int:
    """Fold the journal into the HDF5 file (copy, write, rename), then empty the journal.
    Returns the number of tasks merged."""
    files = _journal(path)
    if not files:
        return 0

    with atomic_path(path) as tmp:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+") as f:
            for p in files:
                with np.load(p, allow_pickle=False) as r:
                    i = int(r["index"])
                    f["status"][i] = int(r["status"])
                    f["error"][i] = str(r["error"])
                    f["time_s"][i] = float(r["time_s"])
                    f["worker"][i] = str(r["worker"])
                    for key in r.files:
                        if key.startswith("out:"):
                            _store_output(f, key[4:], i, r[key])
    for p in files:  # merged: a kill before this line only merges them again (same rows)
        p.unlink()
    try:
        journal_folder(path).rmdir()
    except OSError:  # tasks finished meanwhile, or another process's temporary file
        pass
    return len(files)


def status(path: Path) -> np.ndarray:
    """(n,) int8 task states in the file (PENDING, DONE, FAILED), journal included."""
    with h5py.File(path, "r") as f:
        s = f["status"][:]
    for p in _journal(path):
        with np.load(p, allow_pickle=False) as r:
            s[int(r["index"])] = int(r["status"])
    return s
