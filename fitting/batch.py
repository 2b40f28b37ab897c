"""Batch fits: a CSV of fabrics, one `clothjax fit` per row, run by the sweep engines.

Each row names its test in a `scene` column and sets any of `clothjax fit`'s options in
columns of the same names (dashes or underscores): `target`, `force_extension` and
`shear_angles` (files, relative to the CSV's folder), lab numbers (`bending_length`,
`dc`, `nodes`, `kes_b`, `kes_g`, ...), the known or start values (`fabric`, `density`,
`stretch`, `shear`, `bend`), `free`, the geometry (`length`, `width`, `direction`, ...)
and `noise`, `starts`, `maxiter`. An empty cell leaves the option at its default; a
`name` column labels the row. A row is the same fit as the command line it spells, so its
results equal that single fit's.

The rows become a sweep (`clothjax.sweep`) whose one axis is the CSV and whose task is
`fit_row`, so batch fits run on the same engines, into the same resumable results file.
"""

from __future__ import annotations

import csv
import functools
import math
from pathlib import Path

import numpy as np

from clothjax import sweep
from clothjax.cli import Parser, UsageError

PARAMETERS = {"density": "density_kg_per_m2", "stretch_warp": "stretch_warp_N_per_m",
              "stretch_weft": "stretch_weft_N_per_m", "shear": "shear_N_per_m", "bend_warp": "bend_warp_N_m",
              "bend_weft": "bend_weft_N_m"}
"""The fitted fabric's values each batch fit reports, by the names (with units) of its
saved fits (`clothjax.drape.fabric_attributes`), each with `<name>_stderr` (NaN where the
parameter was not free)."""

OUTPUTS = tuple(n for p in PARAMETERS.values() for n in (p, f"{p}_stderr")) + ("converged", "loss", "n_evals")

FILE_OPTIONS = ("target", "force_extension", "shear_angles")
"""Columns that name files (relative paths are taken from the CSV's folder)."""

NOT_IN_ROWS = ("batch", "out", "resume", "engine", "workers", "scheduler")
"""Options of the command, not of a fit."""


@functools.lru_cache(maxsize=1)  # every row is parsed by it, in the check and in its task
def _fit_parser():
    """(the `clothjax` parser with this package's subcommands, its `fit` subparser)."""
    from .cli import register

    p = Parser(prog="clothjax")
    sub = p.add_subparsers(dest="command", parser_class=Parser)
    register(sub)
    return p, sub.choices["fit"]


def fit_option_defaults() -> dict:
    """Each option a row may set (by its argparse name) and its default."""
    fit = _fit_parser()[1]
    return {a.dest: a.default for a in fit._actions
            if a.option_strings and a.dest not in NOT_IN_ROWS and a.dest != "help"}


def row_arguments(row: dict, folder: Path) -> list[str]:
    """The `clothjax fit` command line (without the program name) a row spells."""
    scene = str(row.get("scene", "")).strip()
    if not scene:
        raise UsageError("the row has no scene")
    argv = ["fit", scene, "--out", "batch-row.h5"]
    for key, value in row.items():
        if key in ("scene", "name", "folder") or str(value).strip() == "":
            continue
        if key in FILE_OPTIONS and not Path(str(value)).is_absolute():
            value = folder / str(value)
        argv.append(f"--{key.replace('_', '-')}={value}")
    return argv


def parse_row(row: dict, folder: Path):
    """The parsed `clothjax fit` arguments of a row."""
    return _fit_parser()[0].parse_args(row_arguments(row, folder))


def _stderr_per_grain(result) -> dict:
    out = dict.fromkeys(PARAMETERS, math.nan)
    for name, value in result.stderr.items():
        v = np.atleast_1d(np.asarray(value, float))
        if name in ("stretch", "bend"):
            out[f"{name}_warp"], out[f"{name}_weft"] = float(v[0]), float(v[-1])
        else:
            out[name] = float(v[0])
    return out


@sweep.task_function
def fit_row(folder: str, **row) -> dict:
    """One batch row's fit (a sweep task): the fitted fabric's values and standard errors
    (`OUTPUTS`), whether it converged, its loss and its number of simulated drapes."""
    from clothjax.drape import fabric_attributes

    from . import fit_joint
    from .cli import fit_request

    args = parse_row(row, Path(folder))
    measurements, fabric = fit_request(args)
    # the engine runs a fit per core already
    result = fit_joint(measurements, fabric=fabric, free=args.free, starts=args.starts, maxiter=args.maxiter,
                       threads=sweep.tasks.worker_threads())
    values = fabric_attributes(result.fabric)
    stderr = _stderr_per_grain(result)
    out = {}
    for p, name in PARAMETERS.items():
        out[name], out[f"{name}_stderr"] = values[name], stderr[p]
    return {**out, "converged": int(result.converged), "loss": float(result.loss), "n_evals": int(result.n_evals)}


def batch_spec(path: str | Path) -> sweep.Spec:
    """The sweep of a batch CSV's rows, every row checked first (a bad one raises
    `UsageError` or `ValueError` naming its row and what is wrong)."""
    from .cli import fit_request

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"batch file {path} not found")
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except (UnicodeDecodeError, csv.Error) as e:
        raise UsageError(f"{path} is not a readable CSV file ({e})") from None
    if not rows:
        raise UsageError(f"batch file {path} has no rows")
    header = list(rows[0])
    if "scene" not in header:
        raise UsageError(f"batch file {path} needs a scene column")
    known = fit_option_defaults()
    for column in header:
        key = column.replace("-", "_")
        if key in NOT_IN_ROWS or (key not in known and key not in ("scene", "name")):
            raise UsageError(f"batch file {path}: column {column!r} is not an option of a fit")
    folder = path.resolve().parent
    for i, row in enumerate(rows, start=1):
        label = f"row {i}" + (f" ({row['name']})" if row.get("name") else "")
        try:
            args = parse_row({k.replace("-", "_"): v for k, v in row.items()}, folder)
            fit_request(args)
        except (UsageError, ValueError, FileNotFoundError) as e:
            raise UsageError(f"{path.name} {label}: {e}") from None
    return sweep.parse({"scene": "fitting.batch:fit_row", "outputs": list(OUTPUTS), "fixed": {"folder": str(folder)},
                        "axes": {"rows": {"csv": path.name}}}, folder)
