"""A sweep's specification: one scene, fixed values, axes; the tasks they expand to.

A spec is a TOML file (or the same as a dict):

    scene = "cusick"                  # "cantilever", "cusick" or "module:function"
    outputs = ["drape_coefficient", "node_count"]

    [fixed]                           # values every task shares
    fabric = "cotton"                 # a named fabric to start from (default cotton)
    resolution = 0.012                # scene options: see `PARAMETERS` and the scene's own

    [axes]                            # each axis: a list, a range, or a CSV of rows
    bending_length = { log = [0.01, 0.04], num = 8 }     # m; B = ρ g c³
    density = { linear = [0.05, 0.35], num = 7 }        # kg/m²
    seed = [0, 1, 2]

    zip = [["specimen_diameter", "support_diameter"]]   # optional: axes varied together

Tasks are the Cartesian product of the axes in the order written (the last varies
fastest); a zipped group is one axis whose members have equal lengths; a CSV axis
(`{ csv = "fabrics.csv" }`, relative to the spec's folder) is a zip of its columns. Task i
is always the same fabric and scene for the same spec, so results are stored by index.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FABRIC_PARAMETERS = {
    "fabric": "a named fabric to start from (`clothjax fabrics`)",
    "density": "areal density, kg/m²", "gsm": "areal density, g/m²",
    "stretch": "tensile stiffness, N/m (both grains)", "stretch_warp": "N/m", "stretch_weft": "N/m",
    "shear": "in-plane shear stiffness, N/m",
    "bend": "bending rigidity, N·m (both grains)", "bend_warp": "N·m", "bend_weft": "N·m",
    "bending_length": "cantilever bending length c, m (both grains; B = ρ g c³ at the task's density)",
    "bending_length_warp": "m", "bending_length_weft": "m",
    "damping": "damping rate, 1/s",
}
"""Names that set the task's fabric (applied to the named fabric; bending lengths last)."""

SCENE_PARAMETERS = {
    "cantilever": ("length", "width", "direction", "resolution", "elements", "mesh", "mesh_seed", "rtol",
                   "max_steps"),
    "cusick": ("specimen_diameter", "support_diameter", "resolution", "seed", "mesh", "mesh_seed", "rtol",
               "max_steps"),
}
"""Keyword arguments of the built-in scenes (`lab.cantilever`, `lab.cusick`) a spec may set."""

OUTPUTS = {
    "cantilever": ("chord_angle", "tip_drop", "bending_length", "standard_bending_length", "steps", "positions"),
    "cusick": ("drape_coefficient", "node_count", "shadow_area", "shadow_profile", "steps", "positions"),
}
"""Outputs of the built-in scenes. A custom scene's are `steps`, `positions` and the keys of
its `Drape.measures()`."""

DEFAULT_OUTPUTS = {"cantilever": ("chord_angle", "bending_length"), "cusick": ("drape_coefficient", "node_count")}

MAX_TASKS = 10_000_000


class SpecError(ValueError):
    """A sweep specification that cannot be run (the message names the key)."""


@dataclass(frozen=True)
class Spec:
    """A parsed sweep specification.

    Attributes:
        scene: "cantilever", "cusick" or "module:function" (called as fn(fabric, **options)
            and returning a `Drape`).
        fixed: values shared by all tasks.
        axes: ordered groups; each group is (names, rows), rows a list of value tuples.
        outputs: what each task keeps.
        text: the canonical JSON the spec's hash is taken of (CSV axes included by value).
    """

    scene: str
    fixed: dict
    axes: tuple
    outputs: tuple
    text: str = field(repr=False)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def names(self) -> tuple[str, ...]:
        """The varied parameters, in axis order."""
        return tuple(n for names, _ in self.axes for n in names)

    def __len__(self) -> int:
        return math.prod(len(rows) for _, rows in self.axes)

    def task(self, index: int) -> dict:
        """Task `index`'s parameters: the fixed values updated by its point on each axis."""
        if not 0 <= index < len(self):
            raise IndexError(f"task {index} out of range (the sweep has {len(self)})")
        out = dict(self.fixed)
        sizes = [len(rows) for _, rows in self.axes]
        for (names, rows), i in zip(self.axes, np.unravel_index(index, sizes) if sizes else ()):
            out.update(zip(names, rows[int(i)]))
        return out

    def columns(self) -> dict[str, list]:
        """Each varied parameter's value per task (task order)."""
        rows = list(itertools.product(*(rows for _, rows in self.axes)))
        out = {n: [] for n in self.names}
        for row in rows:
            for name, value in zip(self.names, itertools.chain.from_iterable(row)):
                out[name].append(value)
        return out


def _axis_values(name: str, value, folder: Path) -> tuple[tuple[str, ...], list[tuple]]:
    if isinstance(value, list):
        if not value:
            raise SpecError(f"axis {name!r} is empty")
        return (name,), [(v,) for v in value]
    if not isinstance(value, dict):
        raise SpecError(f"axis {name!r} must be a list, a range table or a csv table, got {value!r}")
    if "csv" in value:
        path = folder / value["csv"]
        if not path.is_file():
            raise SpecError(f"axis {name!r}: CSV file {path} not found")
        with open(path, newline="") as f:
            table = list(csv.DictReader(f))
        if not table:
            raise SpecError(f"axis {name!r}: CSV file {path} has no rows")
        names = tuple(table[0])
        return names, [tuple(_csv_value(row[n]) for n in names) for row in table]
    kinds = [k for k in ("linear", "log") if k in value]
    if len(kinds) != 1 or "num" not in value:
        raise SpecError(f"axis {name!r}: a range is {{ linear = [start, stop], num = n }} or {{ log = ... }}")
    bounds, num = value[kinds[0]], value["num"]
    if (not isinstance(bounds, list) or len(bounds) != 2 or not isinstance(num, int) or num < 1
            or not all(isinstance(b, (int, float)) and math.isfinite(b) for b in bounds)):
        raise SpecError(f"axis {name!r}: {kinds[0]} needs two finite numbers and num a positive integer")
    if kinds[0] == "log":
        if min(bounds) <= 0:
            raise SpecError(f"axis {name!r}: a log range needs positive bounds, got {bounds}")
        values = np.geomspace(bounds[0], bounds[1], num)
    else:
        values = np.linspace(bounds[0], bounds[1], num)
    return (name,), [(float(v),) for v in values]


def _csv_value(text: str):
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text.strip()


def _check_names(scene: str, names) -> None:
    if ":" in scene:  # a custom scene takes what its function takes
        return
    known = set(FABRIC_PARAMETERS) | set(SCENE_PARAMETERS[scene])
    for name in names:
        if name not in known:
            raise SpecError(f"unknown parameter {name!r} for the {scene} scene: use one of "
                            f"{', '.join(sorted(known))}")


def parse(data: dict, folder: str | Path = ".") -> Spec:
    """A `Spec` from the parsed TOML (`folder`: where CSV axes are looked up)."""
    folder = Path(folder)
    unknown = set(data) - {"scene", "outputs", "fixed", "axes"}
    if unknown:
        raise SpecError(f"unknown key {sorted(unknown)[0]!r} in the spec: use scene, outputs, fixed, axes")
    scene = data.get("scene")
    if not isinstance(scene, str) or not (scene in SCENE_PARAMETERS or scene.count(":") == 1):
        raise SpecError(f"scene must be cantilever, cusick or module:function, got {scene!r}")
    fixed = dict(data.get("fixed", {}))
    axes_table = dict(data.get("axes", {}))
    zips = axes_table.pop("zip", [])
    if not isinstance(zips, list) or not all(isinstance(z, list) and len(z) >= 2 for z in zips):
        raise SpecError("axes.zip must be a list of lists of two or more axis names")
    groups, seen = [], set()
    zipped = {n: tuple(z) for z in zips for n in z}
    for name, value in axes_table.items():
        if name in seen:
            continue
        if name in zipped:
            members = zipped[name]
            missing = [m for m in members if m not in axes_table]
            if missing:
                raise SpecError(f"axes.zip names {missing[0]!r}, which is not an axis")
            parts = [_axis_values(m, axes_table[m], folder) for m in members]
            lengths = {len(rows) for _, rows in parts}
            if len(lengths) != 1:
                raise SpecError(f"zipped axes {list(members)} have different lengths "
                                f"{[len(rows) for _, rows in parts]}")
            names = tuple(n for ns, _ in parts for n in ns)
            rows = [tuple(v for _, rs in parts for v in rs[i]) for i in range(lengths.pop())]
            seen.update(members)
        else:
            names, rows = _axis_values(name, value, folder)
            seen.add(name)
        groups.append((names, rows))
    all_names = [n for names, _ in groups for n in names]
    duplicated = {n for n in all_names if all_names.count(n) > 1} | (set(all_names) & set(fixed))
    if duplicated:
        raise SpecError(f"parameter {sorted(duplicated)[0]!r} is set twice (in fixed and axes, or two axes)")
    _check_names(scene, list(fixed) + all_names)
    outputs = data.get("outputs", DEFAULT_OUTPUTS.get(scene, ("steps",)))
    if isinstance(outputs, str) or not outputs or not all(isinstance(o, str) for o in outputs):
        raise SpecError("outputs must be a non-empty list of names")
    if scene in OUTPUTS:
        for o in outputs:
            if o not in OUTPUTS[scene]:
                raise SpecError(f"unknown output {o!r} for the {scene} scene: use one of {', '.join(OUTPUTS[scene])}")
    spec_json = json.dumps({"scene": scene, "fixed": fixed, "axes": [[list(n), [list(r) for r in rows]]
                                                                     for n, rows in groups],
                            "outputs": list(outputs)}, sort_keys=True)
    spec = Spec(scene, fixed, tuple((names, rows) for names, rows in groups), tuple(outputs), spec_json)
    if len(spec) > MAX_TASKS:
        raise SpecError(f"the sweep has {len(spec):,} tasks, more than {MAX_TASKS:,}")
    if len(spec) == 0:
        raise SpecError("the sweep has no tasks")
    return spec


def load(path: str | Path) -> Spec:
    """Read a sweep spec from a TOML file."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"sweep spec {path} not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SpecError(f"{path} is not valid TOML: {e}") from None
    return parse(data, path.parent)


def from_json(text: str) -> Spec:
    """The `Spec` whose canonical text (`Spec.text`) this is (as stored in a results file)."""
    d = json.loads(text)
    groups = tuple((tuple(n), [tuple(r) for r in rows]) for n, rows in d["axes"])
    return Spec(d["scene"], d["fixed"], groups, tuple(d["outputs"]), text)
