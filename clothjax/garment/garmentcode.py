"""GarmentCode's sewing-pattern files ("specifications", JSON), read and written.

GarmentCode (Korosteleva and Sorkine-Hornung, SIGGRAPH Asia 2023) and its dataset
GarmentCodeData describe a pattern as `pattern.panels.<name>` with 2D `vertices`, `edges`
(`endpoints`, optional `curvature`, `label`), a `translation` and an Euler `rotation`
(degrees) placing the panel around the body, `pattern.stitches` (pairs of {panel, edge},
optionally followed by "right_wrong") and `properties.units_in_meter`. This reader follows
the format as the files use it (written from the format, not from GarmentCode's code):

- Relative curvature coordinates (x, y) of an edge S → E: the point S + x (E − S) +
  y perp(E − S), perp turning 90° counter-clockwise (y > 0: left of S → E).
- "quadratic": params [[x, y]] (or a bare [x, y], or the old form `curvature: [x, y]`);
  "cubic": params [[x1, y1], [x2, y2]]; "circle": params [radius, large_arc, right],
  radius in the file's units, right = the arc bulges to the right of S → E.
- Placement: world = R (x, y, 0) + translation, R = Rz(γ) Ry(β) Rx(α) for rotation
  (α, β, γ) degrees (scipy's extrinsic "xyz"), as GarmentCode's loader and simulator read
  it. GarmentCode itself writes rotations with the intrinsic order: files whose panels turn
  about more than one axis at once are ambiguous, and are read as its loader reads them.
- Units: `units_in_meter` (100: centimetres). GarmentCode's world is y up; clothjax's is
  z up: (x, y, z) → (x, −z, y), so the body's front (+z there) faces −y here.
- `normalize_panel_translation`: the panel's vertices are centred on their mean and the
  mean added to the translation (world x, y), as GarmentCode does once on loading.

Written files are GarmentCode specifications (cm, y up) with clothjax's extensions (a
panel's grain and fabric, its pressed folds and tacks, partial stitches, the pattern's
name) under "clothjax" keys that a GarmentCode reader ignores. A panel's folds:
`clothjax.folds` = [{"start": [x, y], "end": [x, y], "angle_deg": 180, "crease_width": w}]
and `clothjax.tacks` = [[[x, y], [x, y]], ...], points and widths in the panel's vertex
units and coordinates; its cylinder (`Cylinder`, see `arrange`): `clothjax.wrap` =
{"origin": [x, y, z], "axis": [x, y, z], "radius": r} in GarmentCode's world (y up, its
units). A panel without `translation` and `rotation` is read as unplaced (`Panel.placed`),
and `arrange` places it before sewing.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..creases import CREASE_WIDTH
from ..drape import atomic_path
from .pattern import SEAM_EASE, Arc, CubicBezier, Cylinder, Edge, Fold, Line, Panel, Pattern, PatternError, QuadraticBezier, SeamSide, Stitch

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""(x, y, z) y-up → (x, −z, y) z-up: a rotation of 90° about x."""


def _perp(d):
    return np.array([-d[1], d[0]])


def _relative_to_absolute(s, e, p):
    p = np.asarray(p, dtype=np.float64).reshape(2)
    return s + p[0] * (e - s) + p[1] * _perp(e - s)


def _absolute_to_relative(s, e, p):
    d = e - s
    return [float(np.dot(p - s, d) / np.dot(d, d)), float((d[0] * (p - s)[1] - d[1] * (p - s)[0]) / np.dot(d, d))]


def _edge(where: str, spec: dict, vertices: np.ndarray, scale: float, relative: bool) -> Edge:
    try:
        i, j = (int(k) for k in spec["endpoints"])
        s, e = vertices[i], vertices[j]
    except (KeyError, TypeError, ValueError):
        raise PatternError(f"{where}: 'endpoints' must be two vertex indices") from None
    except IndexError:
        raise PatternError(f"{where}: endpoints {spec['endpoints']} index past the panel's "
                           f"{len(vertices)} vertices") from None
    label = str(spec.get("label", ""))
    curve = spec.get("curvature")
    if curve is None:
        return Line(s, e, label=label)
    point = (lambda p: _relative_to_absolute(s, e, p)) if relative else (lambda p: np.asarray(p, float) * scale)
    try:
        if isinstance(curve, (list, tuple)):  # the old form: a quadratic control point
            return QuadraticBezier(s, e, point(curve), label=label)
        kind, params = curve.get("type"), curve.get("params")
        if kind == "quadratic":
            control = params[0] if np.ndim(params) == 2 else params
            return QuadraticBezier(s, e, point(control), label=label)
        if kind == "cubic":
            return CubicBezier(s, e, np.stack([point(params[0]), point(params[1])]), label=label)
        if kind == "circle":
            radius, large_arc, right = params
            return Arc(s, e, float(radius) * scale, bool(large_arc), bool(right), label=label)
    except PatternError as err:
        raise PatternError(f"{where}: {err}") from None
    except (TypeError, ValueError, IndexError, KeyError, AttributeError):
        raise PatternError(f"{where}: malformed curvature {curve!r}") from None
    raise PatternError(f"{where}: unknown curvature type {curve.get('type')!r} (expected quadratic, cubic or circle)")


def _number_list(value, n: int, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64).reshape(n)
    except (TypeError, ValueError):
        raise PatternError(f"{where} must be {n} numbers, got {value!r}") from None
    if not np.all(np.isfinite(a)):
        raise PatternError(f"{where} must be finite, got {value!r}")
    return a


def from_spec(spec: dict, name: str = "garment") -> Pattern:
    """A `Pattern` (z up, m) from a GarmentCode specification already parsed from JSON."""
    if not isinstance(spec, dict) or not isinstance(spec.get("pattern"), dict):
        raise PatternError("not a GarmentCode specification: no 'pattern' object")
    props = spec.get("properties", {}) or {}
    units = props.get("units_in_meter", 100)
    if not (isinstance(units, (int, float)) and math.isfinite(units) and units > 0):
        raise PatternError(f"properties.units_in_meter must be a positive number, got {units!r}")
    scale = 1.0 / float(units)
    relative = props.get("curvature_coords", "relative") != "absolute"
    centre = bool(props.get("normalize_panel_translation", False))
    ext = spec.get("clothjax", {}) or {}
    panels_spec = spec["pattern"].get("panels")
    if not isinstance(panels_spec, dict) or not panels_spec:
        raise PatternError("the specification has no panels")
    order = [p for p in spec["pattern"].get("panel_order", []) if p in panels_spec]
    order += [p for p in panels_spec if p not in order]
    panels = {}
    for pname in order:
        p = panels_spec[pname]
        where = f"panel {pname!r}"
        if not isinstance(p, dict):
            raise PatternError(f"{where} is not an object")
        try:
            vertices = np.asarray(p["vertices"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise PatternError(f"{where}: 'vertices' must be a list of 2D points") from None
        if vertices.ndim != 2 or vertices.shape[1] != 2 or len(vertices) < 2 or not np.all(np.isfinite(vertices)):
            raise PatternError(f"{where}: 'vertices' must be a list of finite 2D points")
        translation = _number_list(p.get("translation", [0, 0, 0]), 3, f"{where}: translation")
        if centre:
            mean = vertices.mean(0)
            vertices = vertices - mean
            translation = translation + np.array([mean[0], mean[1], 0.0])
        vertices = vertices * scale
        edges_spec = p.get("edges")
        if not isinstance(edges_spec, list) or not edges_spec:
            raise PatternError(f"{where}: no 'edges'")
        edges = [_edge(f"{where} edge {k}", e, vertices, scale, relative) for k, e in enumerate(edges_spec)]
        angles = _number_list(p.get("rotation", [0, 0, 0]), 3, f"{where}: rotation")
        rotation = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()  # Rz Ry Rx
        extra = p.get("clothjax", {}) or {}
        # a fold's and a tack's points are in the panel's vertex coordinates
        shift = mean if centre else np.zeros(2)
        point = lambda q, what: (_number_list(q, 2, f"{where}: {what}") - shift) * scale
        folds = []
        for k, f in enumerate(extra.get("folds", []) or []):
            if not isinstance(f, dict):
                raise PatternError(f"{where}: fold {k} is not an object")
            folds.append(Fold(point(f.get("start"), f"fold {k} start"), point(f.get("end"), f"fold {k} end"),
                              angle=math.radians(_number_list(f.get("angle_deg", 180.0), 1, f"{where}: fold {k} angle")[0]),
                              width=_number_list(f.get("crease_width", CREASE_WIDTH / scale), 1,
                                                 f"{where}: fold {k} crease width")[0] * scale))
        tacks = []
        for k, t in enumerate(extra.get("tacks", []) or []):
            if not (isinstance(t, list) and len(t) == 2):
                raise PatternError(f"{where}: tack {k} must be a pair of points")
            tacks.append((point(t[0], f"tack {k}"), point(t[1], f"tack {k}")))
        wrap = extra.get("wrap")
        if wrap is not None:
            if not isinstance(wrap, dict):
                raise PatternError(f"{where}: 'wrap' must be an object with origin, axis and radius")
            wrap = Cylinder(Y_UP_TO_Z_UP @ _number_list(wrap.get("origin"), 3, f"{where}: wrap origin") * scale,
                            Y_UP_TO_Z_UP @ _number_list(wrap.get("axis"), 3, f"{where}: wrap axis"),
                            _number_list(wrap.get("radius"), 1, f"{where}: wrap radius")[0] * scale)
        panels[pname] = Panel(
            edges=tuple(edges),
            wrap=wrap,
            placed="translation" in p or "rotation" in p,
            rotation=Y_UP_TO_Z_UP @ rotation,
            translation=Y_UP_TO_Z_UP @ translation * scale,
            grain=math.radians(float(extra.get("grain_deg", 0.0))),
            fabric=extra.get("fabric"),
            label=str(p.get("label", "")),
            folds=tuple(folds),
            tacks=tuple(tacks),
        )
    stitches = []
    ranges = {int(k): v for k, v in (ext.get("stitch_ranges", {}) or {}).items()}
    for k, st in enumerate(spec["pattern"].get("stitches", []) or []):
        try:
            sides = [SeamSide(str(s["panel"]), int(s["edge"])) for s in st[:2]]
            if len(sides) != 2:
                raise ValueError
        except (KeyError, TypeError, ValueError):
            raise PatternError(f"stitch {k}: must be two {{panel, edge}} objects, got {st!r}") from None
        if k in ranges:
            (a0, a1), (b0, b1) = ranges[k]
            sides = [SeamSide(sides[0].panel, sides[0].edge, a0, a1), SeamSide(sides[1].panel, sides[1].edge, b0, b1)]
        right_wrong = len(st) > 2 and st[2] == "right_wrong"
        stitches.append(Stitch(sides[0], sides[1], reverse=not right_wrong))
    return Pattern(panels, tuple(stitches), name=str(ext.get("name", name)))


def read_garmentcode(source: str | os.PathLike | dict, *, validate: bool = True,
                     length_tolerance: float = SEAM_EASE) -> Pattern:
    """Read a GarmentCode pattern specification (a path to its JSON file, or the parsed dict).

    Returns the `Pattern` in clothjax's frame (z up, m), validated unless `validate=False`.
    Raises `PatternError` (a `ValueError`) naming the file and what is wrong."""
    name, where = "garment", "specification"
    if isinstance(source, dict):
        spec = source
    else:
        path = Path(source)
        where, name = str(path), path.stem.removesuffix("_specification")
        try:
            spec = json.loads(path.read_text())
        except FileNotFoundError:
            raise PatternError(f"{path}: no such file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise PatternError(f"{path}: not a readable JSON file ({err})") from None
    try:
        pattern = from_spec(spec, name)
        return pattern.validate(length_tolerance) if validate else pattern
    except PatternError as err:
        raise PatternError(f"{where}: {err}") from None


def _edge_spec(edge: Edge, index: dict, units: float) -> dict:
    s, e = edge.start, edge.end
    out = {"endpoints": [index[id(edge)][0], index[id(edge)][1]]}
    if isinstance(edge, QuadraticBezier):
        out["curvature"] = {"type": "quadratic", "params": [_absolute_to_relative(s, e, edge.control)]}
    elif isinstance(edge, CubicBezier):
        out["curvature"] = {"type": "cubic", "params": [_absolute_to_relative(s, e, c) for c in edge.controls]}
    elif isinstance(edge, Arc):
        out["curvature"] = {"type": "circle", "params": [edge.radius * units, int(edge.large_arc), int(edge.bulge_right)]}
    if edge.label:
        out["label"] = edge.label
    return out


def to_spec(pattern: Pattern, units_in_meter: float = 100.0) -> dict:
    """The pattern as a GarmentCode specification (y up, in 1/units_in_meter m)."""
    panels, ranges = {}, {}
    for pname, panel in pattern.panels.items():
        vertices = [edge.start for edge in panel.edges]
        n = len(vertices)
        index = {id(edge): (k, (k + 1) % n) for k, edge in enumerate(panel.edges)}
        spec = {}
        if panel.placed:  # an unplaced panel stays so: GarmentCode's files may omit a placement
            spec["translation"] = list(map(float, Y_UP_TO_Z_UP.T @ panel.translation * units_in_meter))
            spec["rotation"] = list(map(float, Rotation.from_matrix(Y_UP_TO_Z_UP.T @ panel.rotation).as_euler(
                "xyz", degrees=True)))
        spec["vertices"] = [list(map(float, v * units_in_meter)) for v in vertices]
        spec["edges"] = [_edge_spec(edge, index, units_in_meter) for edge in panel.edges]
        if panel.label:
            spec["label"] = panel.label
        extra = {}
        if panel.grain:
            extra["grain_deg"] = math.degrees(panel.grain)
        if panel.fabric is not None:
            extra["fabric"] = panel.fabric
        if panel.folds:
            extra["folds"] = [{"start": list(map(float, f.start * units_in_meter)),
                               "end": list(map(float, f.end * units_in_meter)),
                               "angle_deg": math.degrees(f.angle), "crease_width": f.width * units_in_meter}
                              for f in panel.folds]
        if panel.wrap is not None:
            extra["wrap"] = {"origin": list(map(float, Y_UP_TO_Z_UP.T @ panel.wrap.origin * units_in_meter)),
                             "axis": list(map(float, Y_UP_TO_Z_UP.T @ panel.wrap.axis)),
                             "radius": panel.wrap.radius * units_in_meter}
        if panel.tacks:
            extra["tacks"] = [[list(map(float, a * units_in_meter)), list(map(float, b * units_in_meter))]
                              for a, b in panel.tacks]
        if extra:
            spec["clothjax"] = extra
        panels[pname] = spec
    stitches = []
    for k, st in enumerate(pattern.stitches):
        item = [{"panel": st.a.panel, "edge": int(st.a.edge)}, {"panel": st.b.panel, "edge": int(st.b.edge)}]
        if not st.reverse:
            item.append("right_wrong")
        stitches.append(item)
        if (st.a.start, st.a.end, st.b.start, st.b.end) != (0.0, 1.0, 0.0, 1.0):
            ranges[str(k)] = [[st.a.start, st.a.end], [st.b.start, st.b.end]]
    ext = {"name": pattern.name}
    if ranges:
        ext["stitch_ranges"] = ranges
    return {
        "pattern": {"panels": panels, "stitches": stitches, "panel_order": list(pattern.panels)},
        "parameters": {},
        "parameter_order": [],
        "properties": {"curvature_coords": "relative", "normalize_panel_translation": False,
                       "normalized_edge_loops": True, "units_in_meter": units_in_meter},
        "clothjax": ext,
    }


def write_garmentcode(pattern: Pattern, path: str | os.PathLike, units_in_meter: float = 100.0) -> Path:
    """Write the pattern as a GarmentCode specification (JSON; written to a temporary name
    and renamed, so a failed write leaves no half-written file). Returns the path."""
    path = Path(path)
    text = json.dumps(to_spec(pattern, units_in_meter), indent=2)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path
