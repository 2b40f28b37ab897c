"""Arranging panels around the body before sewing: rolled onto cylinders around its parts.

A garment CAD user puts each pattern piece at an arrangement point of the avatar (front
of the torso, back of the left arm, ...) and the piece wraps around that part. Here a
body's parts (`body_parts`: the torso, the arms, the legs) are axes, and `arrange` rolls
panels onto cylinders (`Cylinder`) around them, hugging the skin at a small offset:

- a panel without a placement (`Panel.placed` false: a GarmentCode file without
  `translation` and `rotation`, or a `Panel` built without them) is placed at its
  `Arrangement`: which part, at what angle around it, how far below the part's top. Where
  none is given it is inferred from GarmentCode's way of naming panels ("left_sleeve_f",
  "right_btorso", "pant_b_l", "skirt_front", "wb_back");
- a placed panel keeps its placement and, with `wrap=True`, is rolled around the part
  its name says (else the one whose axis is nearest), keeping its place around that axis.

Rolling does not stretch a panel, so the sewing starts from rest lengths, as from flat.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import jax.numpy as jnp
import numpy as np

from .mannequin import _LEVELS
from .pattern import Cylinder, Panel, Pattern, PatternError

OFFSET = 0.02
"""Default distance of an arranged panel from the skin, m: more than the contact margin and
the thickness, so that no particle starts in contact; less than a seam's pull carries far."""

PARTS = ("torso", "left_arm", "right_arm", "left_leg", "right_leg")
"""The body parts panels are arranged around."""

# Landmarks as fractions of the body's height: the mannequin's, also used for body meshes.
_NECK, _WAIST, _CROTCH = _LEVELS["neck"], _LEVELS["waist"], _LEVELS["crotch"]


@dataclass(frozen=True, eq=False)
class BodyPart:
    """One part of a body as an axis panels are rolled around.

    Attributes:
        name: one of `PARTS`.
        top: (3,) the axis' upper end (the base of the neck, an arm's root at the shoulder,
            a leg's top at the crotch), m.
        bottom: (3,) its lower end (the crotch, a wrist, an ankle), m.
        front: (3,) the unit direction, across the axis, that angle 0 faces (the body's
            front); angle 90° faces `axis × front` (the body's left on the torso).
        reach: the farthest from the axis the part's skin is looked for, m (a ray that is
            still inside the body there has run into another part).
    """

    name: str
    top: np.ndarray
    bottom: np.ndarray
    front: np.ndarray
    reach: float

    @property
    def axis(self) -> np.ndarray:
        """(3,) unit direction from the bottom to the top."""
        d = self.top - self.bottom
        return d / np.linalg.norm(d)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(M,) distance of points (M, 3) from the axis between `bottom` and `top`, m."""
        length = float(np.linalg.norm(self.top - self.bottom))
        h = np.clip((points - self.bottom) @ self.axis, 0.0, length)
        return np.linalg.norm(points - self.bottom - h[:, None] * self.axis, axis=1)


def _part(name, top, bottom, reach):
    top, bottom = np.asarray(top, float), np.asarray(bottom, float)
    a = (top - bottom) / np.linalg.norm(top - bottom)
    front = np.array([0.0, -1.0, 0.0])  # the body faces −y
    front = front - (front @ a) * a
    return BodyPart(name, top, bottom, front / np.linalg.norm(front), float(reach))


def body_parts(body=None) -> dict[str, BodyPart]:
    """The torso, arms and legs of a body (None: the default `Mannequin`; a `Mannequin`; or
    a closed mesh in clothjax's frame from `load_body`) as axes, by name (`PARTS`).

    A mesh's parts are found from horizontal sections (the torso through its waist, the
    legs through the thighs and shins, the arms where they hang beside the torso); a part
    that cannot be found is left out."""
    from .mannequin import Mannequin

    if body is None:
        body = Mannequin.make()
    if isinstance(body, Mannequin):
        levels, axes = np.asarray(body.levels), np.asarray(body.axes)
        parts = np.asarray(body.parts)
        out = {"torso": _part("torso", (0, 0, levels[-1]), (0, 0, 0.0), 1.5 * float(axes.max()))}
        for name, row in (("right_leg", 0), ("left_leg", 1), ("right_arm", 2), ("left_arm", 3)):
            p = parts[row]
            top = p[:3]
            if "arm" in name:  # the capsule starts inside the shoulder: the part where the arm leaves the torso
                top = top + (p[3:6] - top) * 0.06 / np.linalg.norm(p[3:6] - top)
            out[name] = _part(name, top, p[3:6], 2.0 * float(p[6]))
        return out
    return _mesh_parts(body)


def _sections(mesh, z: float) -> list[tuple[np.ndarray, float, float]]:
    """The loops of a mesh's horizontal section at height z, largest first: (centre (2,) m,
    enclosed area m² (of the loop's bounding ellipse), x extent m)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from trimesh.intersections import mesh_plane

    segments = mesh_plane(mesh, (0.0, 0.0, 1.0), (0.0, 0.0, z))[:, :, :2]
    if not len(segments):
        return []
    keys, index = np.unique(np.round(segments.reshape(-1, 2), 7), axis=0, return_inverse=True)
    index = index.reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(index)), (index[:, 0], index[:, 1])), shape=(len(keys),) * 2)
    _, label = connected_components(graph, directed=False)
    out = []
    for k in np.unique(label):
        q = keys[label == k]
        lo, hi = q.min(0), q.max(0)
        out.append(((lo + hi) / 2, float(np.pi / 4 * np.prod(hi - lo)), float(hi[0] - lo[0])))
    return sorted(out, key=lambda loop: -loop[1])


def _mesh_parts(mesh) -> dict[str, BodyPart]:
    lo, hi = np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1])
    floor, height = float(lo[2]), float(hi[2] - lo[2])
    at = lambda f: floor + f * height
    loops = _sections(mesh, at(_WAIST))
    if not loops:
        raise ValueError("the body has no horizontal section at its waist height: is it a standing body, z up?")
    centre, _, width = loops[0]
    out = {"torso": _part("torso", (*centre, at(_NECK)), (*centre, floor), 0.75 * width)}
    legs = {}
    for f in (0.12, 0.38):  # shin and thigh
        two = _sections(mesh, at(f))[:2]
        for c, _, w in two:
            legs.setdefault("left_leg" if c[0] > centre[0] else "right_leg", []).append((c, f, w))
    for name, found in legs.items():
        if len(found) == 2:
            (c0, f0, w0), (c1, f1, w1) = found
            a = np.array([*(c1 - c0), at(f1) - at(f0)])
            top = np.array([*c0, at(f0)]) + a * (_CROTCH + 0.01 - f0) / (f1 - f0)
            out[name] = _part(name, top, (*c0, at(0.03)), 1.2 * max(w0, w1))
    arms = {}
    for f in (0.55, 0.68):  # the forearm and the upper arm, beside the torso in an A-pose
        for c, area, w in _sections(mesh, at(f)):
            if abs(c[0] - centre[0]) > 0.5 * width and area < 0.25 * loops[0][1]:
                arms.setdefault("left_arm" if c[0] > centre[0] else "right_arm", []).append((c, f, w))
    for name, found in arms.items():
        if len(found) >= 2:
            (c0, f0, w0), (c1, f1, w1) = found[0], found[-1]
            a = np.array([*(c1 - c0), at(f1) - at(f0)])
            top = np.array([*c0, at(f0)]) + a * (_NECK - 0.05 - f0) / (f1 - f0)
            out[name] = _part(name, top, np.array([*c0, at(f0)]) - 0.5 * a, 1.2 * max(w0, w1))
    return out


@dataclass(frozen=True)
class Arrangement:
    """Where an unplaced panel starts: rolled around a body part (see the module's docstring).

    Attributes:
        part: the body part, one of `PARTS`.
        angle: degrees around the part's axis of the panel's `anchor` (its middle by
            default), from the body's front (0: front, 180: back, 90: the body's left side).
        drop: how far the panel's top (its largest v) lies below the part's top, m along
            the axis (negative: above it; a trouser leg's top at the waist).
        turn: degrees the outline is turned in its plane first (counter-clockwise), so that
            its v axis runs along the part, towards the part's top.
        outside: whether the outline is drawn as seen from outside the garment (False: as
            seen from the front through the body, GarmentCode's way with back panels).
        anchor: which side of the (turned) outline lies at `angle`: "middle", "start" (its
            least u: the side the angle grows away from) or "end" (its greatest u). A half
            panel's ("left_ftorso") inner side sits on the body's midline.
    """

    part: str = "torso"
    angle: float = 0.0
    drop: float = 0.0
    turn: float = 0.0
    outside: bool = True
    anchor: str = "middle"

    def __post_init__(self):
        if self.part not in PARTS:
            raise PatternError(f"unknown body part {self.part!r} (parts: {', '.join(PARTS)})")
        if self.anchor not in ("middle", "start", "end"):
            raise PatternError(f"an arrangement's anchor must be 'middle', 'start' or 'end', got {self.anchor!r}")
        for name in ("angle", "drop", "turn"):
            if not math.isfinite(getattr(self, name)):
                raise PatternError(f"an arrangement's {name} must be finite, got {getattr(self, name)}")


def infer_arrangement(name: str, panel: Panel, height: float = 1.72, pattern: Pattern | None = None) -> Arrangement:
    """An `Arrangement` from a panel's name and label in GarmentCode's style: "sleeve" or
    "arm" with "left"/"right" dresses an arm, "pant" or "leg" in the name with a
    left/right mark ("_l", "_r") a leg, anything else the torso; "back" or a "b"/"b…torso"
    mark the back; "skirt", "wb" (waistband) or the label "leg" hang from the waist.
    A sleeve is turned with its armhole (its edges sewn to the bodice, from `pattern`; else
    its wider end) towards the shoulder. `height`: the body's, m."""
    low = name.lower()
    words = set(re.split(r"[^a-z]+", low))
    tokens = words | {panel.label.lower()}
    side = "left" if ("left" in low or tokens & {"l"}) else "right" if ("right" in low or tokens & {"r"}) else None
    back = "back" in low or bool(tokens & {"b", "btorso", "bsleeve", "bskirt"})
    angle = 180.0 if back else 0.0
    if "sleeve" in low or "arm" in tokens:
        if side is None:
            raise PatternError(f"panel {name!r}: cannot tell which arm it dresses (put left or right in its "
                                 "name, or give it a placement or an Arrangement)")
        return Arrangement(f"{side}_arm", angle, 0.0, _sleeve_turn(name, panel, pattern), outside=not back)
    if "pant" in low or "trouser" in low or "leg" in words:
        if side is None:
            raise PatternError(f"panel {name!r}: cannot tell which leg it dresses (put left or right in its "
                                 "name, or give it a placement or an Arrangement)")
        return Arrangement(f"{side}_leg", angle, -(_WAIST - _CROTCH - 0.01) * height, outside=not back)
    lower = "skirt" in low or "wb" in tokens or panel.label.lower() == "leg"
    drop = (_NECK - _WAIST) * height if lower else 0.0
    # a left or right half starts at the midline: on the front the body's left lies where
    # the angle grows, on the back where it falls
    anchor = "middle" if side is None else "start" if (side == "left") != back else "end"
    return Arrangement("torso", angle, drop, outside=not back, anchor=anchor)


def _sleeve_turn(name: str, panel: Panel, pattern: Pattern | None) -> float:
    """Degrees to turn a sleeve's outline so that it runs along v with its cap up: towards
    its armhole (the edges sewn to a panel that is not a sleeve) if `pattern` says which,
    else towards its wider end."""
    q = panel.outline(16)
    centre = q.mean(0)
    armhole = [side for st in (pattern.stitches if pattern is not None else ()) for side, other in
               ((st.a, st.b), (st.b, st.a)) if side.panel == name and "sleeve" not in other.panel.lower()]
    if armhole:
        points = np.concatenate([panel.edges[side.edge].points(np.linspace(side.start, side.end, 9))
                                 for side in armhole])
        up = points.mean(0) - centre
    else:
        _, vectors = np.linalg.eigh((q - centre).T @ (q - centre))
        up = vectors[:, 1]
        t = (q - centre) @ up
        across = np.array([-up[1], up[0]])
        widths = [np.ptp((q - centre)[e] @ across) if e.sum() > 1 else 0.0
                  for e in (t > np.quantile(t, 0.85), t < np.quantile(t, 0.15))]
        up = up if widths[0] >= widths[1] else -up
    return math.degrees(math.atan2(up[0], up[1]))  # turns `up` onto +v


def _samples(panel: Panel, spacing: float = 0.02) -> np.ndarray:
    """(M, 2) points on and inside a panel's outline, m: where its particles will be."""
    from matplotlib.path import Path

    outline = panel.outline(16)
    lo, hi = outline.min(0), outline.max(0)
    grid = np.stack(np.meshgrid(*[np.arange(lo[d], hi[d], spacing) for d in range(2)]), -1).reshape(-1, 2)
    inside = grid[Path(outline).contains_points(grid)]
    return np.concatenate([outline, inside])


def _exits(sdf, feet: np.ndarray, directions: np.ndarray, reach: float, steps: int = 96) -> np.ndarray:
    """(M,) how far along each ray (from the axis' feet (M, 3), along unit directions (M, 3))
    the skin is crossed outwards the first time after being inside, m; 0 for a ray that
    never enters, `reach` for one still inside there."""
    t = np.linspace(0.0, reach, steps)
    points = feet[:, None, :] + t[None, :, None] * directions[:, None, :]
    inside = np.asarray(sdf(jnp.asarray(points.reshape(-1, 3)))).reshape(len(feet), steps) < 0
    entered = np.maximum.accumulate(inside, axis=1)
    out = entered & ~inside
    first = np.where(out.any(1), np.argmax(out, axis=1), np.where(entered[:, -1], steps - 1, 0))
    return t[first]


def _hug(sdf, part: BodyPart, place, offset: float) -> float:
    """The radius of the cylinder around `part` onto which a panel rolls at `offset` from
    the skin, found by rolling and measuring a few times over. `place(radius)`: the panel's
    flat placed points (M, 3), its plane's normal and its centre, m (an arranged panel's
    placement follows the radius it is tangent to)."""
    radius = part.reach
    for _ in range(5):
        rolled = Cylinder(part.top, part.axis, radius).roll(*place(radius))
        r = rolled - part.top
        feet = part.top + (r @ part.axis)[:, None] * part.axis
        radial = rolled - feet
        directions = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
        radius = float(np.max(_exits(sdf, feet, directions, part.reach))) + offset
    return radius


def _extent(part: BodyPart, flat: np.ndarray, normal: np.ndarray) -> tuple[float, float, float]:
    """A flat placed panel's width round the part's axis and its height range along it, m."""
    a = part.axis - (part.axis @ normal) * normal
    t = np.cross(a / np.linalg.norm(a), normal)
    h = (flat - part.top) @ part.axis
    return float(np.ptp(flat @ t)), float(h.min()), float(h.max())


def _arrangement(panel: Panel, arrangement: Arrangement, part: BodyPart):
    """An unplaced panel at its arrangement: (place(radius) → (flat points (M, 3), normal,
    centre), placement(radius) → (rotation, translation)), flat and tangent to the
    cylinder of that radius at the anchor."""
    c, s = math.cos(math.radians(arrangement.turn)), math.sin(math.radians(arrangement.turn))
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    if not arrangement.outside:  # seen from inside: turned over about v
        turn = np.diag([-1.0, 1.0, -1.0]) @ turn
    samples = _samples(panel)
    q = samples @ turn[:2, :2].T
    anchor = {"start": q[:, 0].min(), "end": q[:, 0].max(),
              "middle": 0.5 * (q[:, 0].min() + q[:, 0].max())}[arrangement.anchor]
    a, f = part.axis, part.front
    g = np.cross(a, f)
    theta = math.radians(arrangement.angle)
    d = math.cos(theta) * f + math.sin(theta) * g  # where the anchor faces
    t = -math.sin(theta) * f + math.cos(theta) * g  # round the part, the way the angle grows
    rotation = np.stack([t, a, np.cross(t, a)], 1) @ turn
    centre = panel.outline().mean(0) @ rotation[:, :2].T

    def placement(radius):
        return rotation, part.top - (q[:, 1].max() + arrangement.drop) * a + radius * d - anchor * t

    def place(radius):
        _, translation = placement(radius)
        flat = np.concatenate([samples, np.zeros((len(samples), 1))], 1) @ rotation.T + translation
        return flat, rotation[:, 2], centre + translation

    return place, placement


def arrange(pattern: Pattern, body=None, *, arrangement: dict | None = None, wrap: bool = False,
            offset: float = OFFSET) -> Pattern:
    """The pattern with its panels arranged around the body (see the module's docstring).

    Args:
        body: None (the default `Mannequin`), a `Mannequin`, or a mesh from `load_body`.
        arrangement: {panel name: `Arrangement`} for panels to place at an arrangement
            (placed or not); unplaced panels missing from it are inferred
            (`infer_arrangement`).
        wrap: also roll every placed panel around a part where it is: the part its name
            says (`infer_arrangement`), else the one whose axis is nearest.
        offset: the panels' distance from the skin, m.

    Raises `PatternError` naming a panel that cannot be arranged (an unknown panel or part,
    a part the body does not have, an unplaced panel whose part cannot be inferred)."""
    from .body import body_collider
    from .mannequin import Mannequin

    if not (math.isfinite(offset) and offset > 0):
        raise PatternError(f"the arrangement's offset must be a positive length in metres, got {offset}")
    arrangement = dict(arrangement or {})
    for name, a in arrangement.items():
        if name not in pattern.panels:
            raise PatternError(f"arrangement for unknown panel {name!r} (panels: {', '.join(pattern.panels)})")
        if not isinstance(a, Arrangement):
            raise PatternError(f"panel {name!r}: its arrangement must be an Arrangement, got {type(a).__name__}")
    todo = [n for n, p in pattern.panels.items() if n in arrangement or not p.placed or (wrap and p.wrap is None)]
    if not todo:
        return pattern
    body = Mannequin.make() if body is None else body
    parts = body_parts(body)
    sdf = (body if isinstance(body, Mannequin) else body_collider(body)).signed_distance
    height = float(parts["torso"].top[2] - parts["torso"].bottom[2]) / _NECK
    jobs = {}  # panel → (part, place(radius), placement(radius) or None)
    for name in todo:
        panel = pattern.panels[name]
        if name in arrangement or not panel.placed:
            a = arrangement.get(name) or infer_arrangement(name, panel, height, pattern)
            if a.part not in parts:
                raise PatternError(f"panel {name!r}: the body has no {a.part.replace('_', ' ')} to arrange it on")
            jobs[name] = (parts[a.part], *_arrangement(panel, a, parts[a.part]))
        else:
            flat = (panel.place(_samples(panel)), panel.rotation[:, 2], panel.place(panel.outline().mean(0)[None])[0])
            try:  # the part its name says, else the nearest
                part = parts[infer_arrangement(name, panel, height, pattern).part]
            except (PatternError, KeyError):
                part = min(parts.values(), key=lambda p: float(p.distance(flat[2][None])[0]))
            jobs[name] = (part, lambda radius, flat=flat: flat, None)
    # One cylinder per part, wide enough for every panel round it at once: the panels
    # round it at one height (a front and a back) must fit side by side, or they overlap
    # where they meet (a garment is wider than the body it dresses).
    hugs = {name: _hug(sdf, part, place, offset) for name, (part, place, _) in jobs.items()}
    extents = {name: _extent(part, *place(hugs[name])[:2]) for name, (part, place, _) in jobs.items()}
    radius = {}
    for name, (part, _, _) in jobs.items():
        _, lo, hi = extents[name]
        around = sum(w for n, (w, l, h) in extents.items() if jobs[n][0] is part and l < hi and lo < h)
        radius[part.name] = max(radius.get(part.name, 0.0), hugs[name], around / (2 * math.pi))
    panels = dict(pattern.panels)
    for name, (part, place, placement) in jobs.items():
        r = radius[part.name]
        rotation, translation = (panels[name].rotation, panels[name].translation) if placement is None \
            else placement(r)
        panels[name] = replace(panels[name], rotation=rotation, translation=translation,
                               wrap=Cylinder(part.top, part.axis, r), placed=True)
    return replace(pattern, panels=panels)
