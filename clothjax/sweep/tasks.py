"""Running one task of a sweep: its fabric, its drape, the outputs it keeps.

`run_task` is what the engines' workers call. It never raises for a failed drape: the
failure (one line) is part of the result, so the sweep records it and goes on.
"""

from __future__ import annotations

import functools
import importlib
import os
import socket
import time

import numpy as np

from .spec import FABRIC_PARAMETERS, Spec, SpecError, from_json

INTEGER_OUTPUTS = ("node_count", "steps", "converged", "n_evals")
"""Outputs stored as integers (missing: -1); the others are float64 (missing: NaN)."""


def task_fabric(params: dict):
    """The fabric of a task's parameters (`spec.FABRIC_PARAMETERS`)."""
    from .. import named_fabrics
    from ..fabric import GRAVITY

    fabrics = named_fabrics()
    name = params.get("fabric", "cotton")
    if name not in fabrics:
        raise SpecError(f"unknown fabric {name!r}: choose from {', '.join(fabrics)}")
    f = fabrics[name]
    changes = {}
    if "gsm" in params:
        changes["density"] = float(params["gsm"]) / 1e3
    for key in ("density", "shear", "damping"):
        if key in params:
            changes[key] = float(params[key])
    for key in ("stretch", "bend"):
        both = np.asarray(getattr(f, key)).astype(float)
        if key in params:
            both[:] = float(params[key])
        for i, grain in enumerate(("warp", "weft")):
            if f"{key}_{grain}" in params:
                both[i] = float(params[f"{key}_{grain}"])
        changes[key] = both
    f = f.replace(**changes)
    c = np.asarray(f.bending_length).astype(float)
    if "bending_length" in params:
        c[:] = float(params["bending_length"])
    for i, grain in enumerate(("warp", "weft")):
        if f"bending_length_{grain}" in params:
            c[i] = float(params[f"bending_length_{grain}"])
    if any(k.startswith("bending_length") for k in params):
        f = f.replace(bend=float(f.density) * GRAVITY * c**3)
    return f


def task_function(fn):
    """Mark `fn` as a sweep task of its own: called as fn(**parameters) with the task's
    parameters as they are (no fabric built from them), it returns the task's outputs as a
    dict of numbers and arrays (e.g. `fitting.batch.fit_row`, one fit per task)."""
    fn.clothjax_task = True
    return fn


def _scene_function(scene: str):
    from .. import lab

    if scene in ("cantilever", "cusick"):
        return getattr(lab, scene)
    module, _, name = scene.partition(":")
    try:
        fn = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise SpecError(f"scene {scene!r}: cannot import it ({e})") from None
    return fn


LAB_MEASURES = ("drape_coefficient", "node_count", "shadow_area", "chord_angle", "tip_drop", "bending_length",
                "standard_bending_length")
"""Outputs that are the `lab` function of the same name applied to the drape."""


def _outputs(drape, names) -> dict:
    from .. import lab

    out = {}
    measures = None
    for name in names:
        if name == "positions":
            out[name] = np.asarray(drape.positions)
            out["faces"] = np.asarray(drape.faces)
        elif name == "steps":
            out[name] = int(drape.steps)
        elif name == "shadow_profile":
            out[name] = np.asarray(lab.shadow_profile(drape)[1])
        elif name in LAB_MEASURES:
            value = getattr(lab, name)(drape)  # node_count is an int already; the others 0-d arrays
            out[name] = value if isinstance(value, int) else float(value)
        else:
            measures = drape.measures() if measures is None else measures
            if name not in measures:
                raise SpecError(f"output {name!r} is not a measure of this drape: use one of {', '.join(measures)}")
            out[name] = float(measures[name])
    return out


@functools.lru_cache(maxsize=4)
def _spec(text: str) -> Spec:
    return from_json(text)


_THREADS = None
"""This process's share of the cores, once `limit_threads` has set it."""


def limit_threads(threads: int | None) -> None:
    """Run this process's XLA and BLAS on `threads` threads (once, before jax's first
    computation; later calls do nothing). Workers that share a machine's cores each
    take their share instead of all contending for all cores."""
    global _THREADS
    if _THREADS is not None or threads is None:
        return
    _THREADS = int(threads)
    from jax._src import xla_bridge

    if not xla_bridge._backends:  # flags are read when the backend starts
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = (f"{flags} --xla_cpu_multi_thread_eigen={'true' if threads > 1 else 'false'} "
                                   f"intra_op_parallelism_threads={threads}").strip()
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads)


def worker_threads() -> int:
    """The cores this worker process may use (its share, `limit_threads`), 1 if not set:
    a task that could run things at once (a fit's drapes) uses no more."""
    return 1 if _THREADS is None else _THREADS


def run_task(spec_text: str, index: int, threads: int | None = None) -> dict:
    """Task `index` of the spec (given by its canonical text). Returns {"index", "status"
    ("done" or "failed"), "outputs" (dict of numbers and arrays), "error" (one line or ""),
    "time_s", "worker" (host:pid)}."""
    limit_threads(threads)
    from ..errors import error_message

    start = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    try:
        spec = _spec(spec_text)
        params = spec.task(index)
        fn = _scene_function(spec.scene)
        if getattr(fn, "clothjax_task", False):
            raw = fn(**params)
            missing = [k for k in spec.outputs if k not in raw]
            if missing:
                raise SpecError(f"the task returned no output {missing[0]!r}")
            outputs = {k: raw[k] for k in spec.outputs}
        else:
            fabric = task_fabric(params)
            options = {k: v for k, v in params.items() if k not in FABRIC_PARAMETERS}
            outputs = _outputs(fn(fabric, **options), spec.outputs)
        status, error = "done", ""
    except Exception as e:  # a failed drape is a result: recorded, and the sweep goes on
        outputs, status, error = {}, "failed", f"{type(e).__name__}: {error_message(e)}"
    return {"index": int(index), "status": status, "outputs": outputs, "error": error,
            "time_s": time.perf_counter() - start, "worker": worker}
