"""Sewing patterns: flat panels with curved edges, placed around a body, and their stitches.

A pattern is data on the host (numpy), independent of any mesh: `clothjax.garment.meshing`
turns it into particles. Each panel's outline is given in its own flat material
coordinates (u, v), m, as a closed loop of edges (straight, quadratic or cubic Bézier,
circular arc); its placement (rotation R, translation t) puts the material point (u, v) at
R (u, v, 0) + t in the world (z up, m), as the panel lies before sewing, and an optional
`Cylinder` rolls the placed panel around a body part (without stretching it). A panel
without a placement (`Panel.placed` false) is placed by `arrange`. A stitch joins a
stretch of one edge to a stretch of another edge, of the same panel or another one.

Garment structure in these terms (after the seed paper's pattern model):
- a **seam** is a stitch between two panels;
- a **dart** is a wedge cut into a panel's outline whose two legs are stitched together
  (a same-panel stitch); the sewing closes it and shapes the panel into a cone;
- a **pleat** is a set of pressed `Fold`s across a panel (a knife pleat: a mountain fold
  and a valley fold `depth` apart, `knife_pleat`), optionally tacked across its top
  through its three layers (`Panel.tacks`: pairs of outline points sewn together). The panel is
  placed already folded, and the crease of each fold holds its pressed angle with the
  fabric's bending (`clothjax.Creases`).
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..creases import CREASE_WIDTH

SEAM_EASE = 0.3
"""Default largest relative difference between the lengths of two stitched stretches.
Sewing eases (gathers) the longer one into the shorter: GarmentCode's own pencil dress
sews 28.7 cm of bodice onto 22.0 cm of skirt (23 %), its flare skirt's front waistband is
8.8 % longer than the skirt's waist. A larger difference is taken to be a wrong stitch."""

DENSE = 256
"""Points per curved edge for lengths and arc-length sampling (relative error ~1e-6)."""


class PatternError(ValueError):
    """A sewing pattern that cannot be sewn, naming the panel, edge or stitch at fault."""


def _vec2(p, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise PatternError(f"{what} must be a finite 2D point (u, v), got {p!r}")
    return a


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def polygon_area(p: np.ndarray) -> float:
    """Signed area of a closed polygon (M, 2), m² (> 0 counter-clockwise)."""
    return 0.5 * float(np.sum(_cross(p, np.roll(p, -1, 0))))


# ------------------------------------------------------------------------------ edges
@dataclass(frozen=True, eq=False)
class Edge(abc.ABC):
    """A curve from `start` to `end` in a panel's material coordinates (u, v), m.

    Attributes:
        start, end: (2,) end points, m.
        label: an optional name (GarmentCode's edge labels, e.g. "lower_interface").
    """

    start: np.ndarray
    end: np.ndarray
    label: str = field(default="", kw_only=True)

    def __post_init__(self):
        object.__setattr__(self, "start", _vec2(self.start, "an edge's start"))
        object.__setattr__(self, "end", _vec2(self.end, "an edge's end"))

    @abc.abstractmethod
    def points(self, t: np.ndarray) -> np.ndarray:
        """(M, 2) points at curve parameters t ∈ [0, 1] (not uniform in arc length)."""

    @abc.abstractmethod
    def reversed(self) -> "Edge":
        """The same curve from `end` to `start`."""

    @property
    def chord(self) -> float:
        """Straight-line distance from start to end, m."""
        return float(np.linalg.norm(self.end - self.start))

    def _dense(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.points(np.linspace(0.0, 1.0, DENSE + 1))
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        return p, s

    @property
    def length(self) -> float:
        """Arc length, m."""
        return float(self._dense()[1][-1])

    def at_lengths(self, fraction: np.ndarray) -> np.ndarray:
        """(M, 2) points at the given fractions of the arc length (0 = start, 1 = end)."""
        p, s = self._dense()
        target = np.asarray(fraction, dtype=np.float64) * s[-1]
        return np.stack([np.interp(target, s, p[:, 0]), np.interp(target, s, p[:, 1])], axis=-1)


@dataclass(frozen=True, eq=False)
class Line(Edge):
    """A straight edge."""

    def points(self, t):
        t = np.asarray(t, dtype=np.float64)[:, None]
        return self.start + t * (self.end - self.start)

    def reversed(self):
        return Line(self.end, self.start, label=self.label)

    @property
    def length(self):
        return self.chord

    def at_lengths(self, fraction):
        return self.points(np.asarray(fraction, dtype=np.float64))


@dataclass(frozen=True, eq=False)
class QuadraticBezier(Edge):
    """A quadratic Bézier edge with one control point (2,), m."""

    control: np.ndarray = None

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "control", _vec2(self.control, "a quadratic edge's control point"))

    def points(self, t):
        t = np.asarray(t, dtype=np.float64)[:, None]
        return (1 - t) ** 2 * self.start + 2 * (1 - t) * t * self.control + t**2 * self.end

    def reversed(self):
        return QuadraticBezier(self.end, self.start, self.control, label=self.label)


@dataclass(frozen=True, eq=False)
class CubicBezier(Edge):
    """A cubic Bézier edge with two control points (2, 2), m (the first nearer `start`)."""

    controls: np.ndarray = None

    def __post_init__(self):
        super().__post_init__()
        c = np.asarray(self.controls, dtype=np.float64)
        if c.shape != (2, 2) or not np.all(np.isfinite(c)):
            raise PatternError(f"a cubic edge needs two finite control points, shape (2, 2), got {self.controls!r}")
        object.__setattr__(self, "controls", c)

    def points(self, t):
        t = np.asarray(t, dtype=np.float64)[:, None]
        c1, c2 = self.controls
        return (1 - t) ** 3 * self.start + 3 * (1 - t) ** 2 * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * self.end

    def reversed(self):
        return CubicBezier(self.end, self.start, self.controls[::-1], label=self.label)


@dataclass(frozen=True, eq=False)
class Arc(Edge):
    """A circular arc of `radius` (m) from `start` to `end`, as in SVG and GarmentCode:
    of the two circles through the end points, and the two arcs of each, the one that
    bulges to the right of start → end if `bulge_right`, the longer one if `large_arc`.
    A radius below half the chord is raised to it (a half circle)."""

    radius: float = None
    large_arc: bool = False
    bulge_right: bool = False

    def __post_init__(self):
        super().__post_init__()
        r = float(self.radius) if self.radius is not None else float("nan")
        if not (np.isfinite(r) and r > 0):
            raise PatternError(f"an arc's radius must be a positive length, got {self.radius!r}")
        if self.chord == 0:
            raise PatternError("an arc's end points coincide")
        object.__setattr__(self, "radius", max(r, 0.5 * self.chord))

    @property
    def centre(self) -> np.ndarray:
        """(2,) the circle's centre in the panel's (u, v), m."""
        d = self.end - self.start
        half = 0.5 * self.chord
        h = math.sqrt(max(self.radius**2 - half**2, 0.0))
        left = np.array([-d[1], d[0]]) / self.chord
        side = 1.0 if self.bulge_right != self.large_arc else -1.0
        return 0.5 * (self.start + self.end) + side * h * left

    @property
    def sweep(self) -> float:
        """Signed angle swept from start to end about the centre, rad (> 0 counter-clockwise)."""
        small = 2.0 * math.asin(min(1.0, 0.5 * self.chord / self.radius))
        size = 2.0 * math.pi - small if self.large_arc else small
        return size if self.bulge_right else -size

    def points(self, t):
        c = self.centre
        a0 = math.atan2(*(self.start - c)[::-1])
        angle = a0 + np.asarray(t, dtype=np.float64) * self.sweep
        return c + self.radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)

    def reversed(self):
        return Arc(self.end, self.start, self.radius, self.large_arc, not self.bulge_right, label=self.label)

    @property
    def length(self):
        return abs(self.sweep) * self.radius

    def at_lengths(self, fraction):
        return self.points(np.asarray(fraction, dtype=np.float64))


# ------------------------------------------------------------------------------ panels
def _rotation(r) -> np.ndarray:
    r = np.eye(3) if r is None else np.asarray(r, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)) or not np.allclose(r @ r.T, np.eye(3), atol=1e-9) \
            or np.linalg.det(r) < 0:
        raise PatternError("a panel's rotation must be a proper 3×3 rotation matrix")
    return r


@dataclass(frozen=True, eq=False)
class Cylinder:
    """A cylinder a placed panel is rolled onto before sewing (the seed's 2D → 3D start).

    The flat, placed panel is bent around the axis without stretching: a point at arc
    length s across the axis (measured in the panel's plane from the axis' foot) and height
    h along it goes to angle s / radius around the axis at `radius`; points off the panel's
    plane (the layers of a folded pleat) keep their distance from it. The panel's plane
    must not face along the axis; the axis is taken parallel to the plane (its projection).

    Attributes:
        origin: (3,) a point on the axis, m (z up).
        axis: (3,) the axis' direction (unit).
        radius: the distance the panel lies at from the axis, m.
    """

    origin: np.ndarray
    axis: np.ndarray
    radius: float

    def __post_init__(self):
        origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        axis = np.asarray(self.axis, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or axis.shape != (3,) or not np.all(np.isfinite(origin)) \
                or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-12:
            raise PatternError("a cylinder needs a finite 3D origin and a non-zero 3D axis")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise PatternError(f"a cylinder's radius must be a positive length in metres, got {self.radius}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "axis", axis / np.linalg.norm(axis))
        object.__setattr__(self, "radius", float(self.radius))

    def roll(self, points: np.ndarray, normal: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """(M, 3) the points (M, 3) of a flat panel whose plane has unit `normal` and passes
        through `centre` (3,), rolled onto the cylinder, m."""
        n = normal if (centre - self.origin) @ normal >= 0 else -normal  # outwards, away from the axis
        a = self.axis - (self.axis @ n) * n
        if np.linalg.norm(a) < 0.3:  # the axis within ~17° of the panel's normal
            raise PatternError("the cylinder's axis runs through the panel's plane, not along it")
        a = a / np.linalg.norm(a)
        t = np.cross(a, n)
        r = points - self.origin
        h, s = r @ a, r @ t
        depth = (points - centre) @ n  # off the plane: a folded layer
        angle = s / self.radius
        radial = np.cos(angle)[:, None] * n + np.sin(angle)[:, None] * t
        return self.origin + h[:, None] * a + (self.radius + depth)[:, None] * radial


@dataclass(frozen=True, eq=False)
class Fold:
    """A pressed fold straight across a panel (one fold of a pleat).

    Attributes:
        start, end: (2,) where the fold line meets the panel's outline, in (u, v), m.
        angle: the pressed fold angle, rad: +π folds the two sides flat with their front
            faces together (a valley fold seen from the front), −π with their backs
            together (a mountain fold); smaller angles leave the crease open.
        width: the crease's width, m (its stiffness is the fabric's bending rigidity across
            the line over this width, `clothjax.Creases`).
    """

    start: np.ndarray
    end: np.ndarray
    angle: float = math.pi
    width: float = CREASE_WIDTH

    def __post_init__(self):
        object.__setattr__(self, "start", _vec2(self.start, "a fold's start"))
        object.__setattr__(self, "end", _vec2(self.end, "a fold's end"))
        if not (np.isfinite(self.angle) and 0.0 < abs(self.angle) <= math.pi + 1e-12):
            raise PatternError(f"a fold's angle must be within ±180° and not 0, got {math.degrees(self.angle):g}°")
        if not (np.isfinite(self.width) and self.width > 0):
            raise PatternError(f"a fold's crease width must be a positive length in metres, got {self.width}")


@dataclass(frozen=True, eq=False)
class Panel:
    """One flat pattern piece.

    Attributes:
        edges: the outline, a closed loop of edges (each starts where the previous ends),
            either orientation, in the panel's material coordinates (u, v), m.
        rotation: (3, 3) rotation placing the panel in the world before sewing.
        translation: (3,) m; material point (u, v) starts at rotation @ (u, v, 0) + translation.
        wrap: optional `Cylinder` the placed panel is rolled onto (see `arrange`).
        grain: warp direction in the (u, v) plane, rad from the u axis (default 0: the warp
            runs along u).
        fabric: optional name of the panel's fabric (a key of the fabrics a garment is
            sewn with); None for the garment's main fabric.
        label: optional name of the body part (GarmentCode's panel label, e.g. "body").
        folds: pressed folds across the panel (pleats); they may not cross or touch.
        tacks: pairs of points on the outline sewn together ((2,), (2,)) m: a pleat stitched
            across its top.
        placed: whether the panel has a placement (default: whether a rotation or a
            translation is given); `sew` places an unplaced panel by `arrange` first
            (`mesh_pattern` alone lays it flat at the origin).
    """

    edges: tuple[Edge, ...]
    rotation: np.ndarray = None
    translation: np.ndarray = None
    grain: float = 0.0
    fabric: str | None = None
    label: str = ""
    folds: tuple[Fold, ...] = ()
    tacks: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    wrap: Cylinder | None = None
    placed: bool | None = None

    def __post_init__(self):
        if self.placed is None:
            object.__setattr__(self, "placed", self.rotation is not None or self.translation is not None)
        if self.wrap is not None and not isinstance(self.wrap, Cylinder):
            raise PatternError(f"a panel's wrap must be a Cylinder, got {type(self.wrap).__name__}")
        object.__setattr__(self, "edges", tuple(self.edges))
        object.__setattr__(self, "folds", tuple(self.folds))
        object.__setattr__(self, "tacks", tuple((_vec2(a, "a tack's point"), _vec2(b, "a tack's point"))
                                                for a, b in self.tacks))
        object.__setattr__(self, "rotation", _rotation(self.rotation))
        t = np.zeros(3) if self.translation is None else np.asarray(self.translation, dtype=np.float64).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise PatternError(f"a panel's translation must be a finite 3D vector, got {self.translation!r}")
        object.__setattr__(self, "translation", t)
        if not np.isfinite(self.grain):
            raise PatternError("a panel's grain angle must be finite")

    def place(self, uv: np.ndarray) -> np.ndarray:
        """(M, 3) world positions of material points of the placed panel (rolled onto its
        `wrap` if it has one), m: (M, 2) points in the panel, or (M, 3) points in its frame
        (the third coordinate off its plane, as a folded pleat's layers lie)."""
        uv = np.asarray(uv, dtype=np.float64)
        local = uv if uv.shape[-1] == 3 else np.concatenate([uv, np.zeros((*uv.shape[:-1], 1))], -1)
        flat = local @ self.rotation.T + self.translation
        if self.wrap is None:
            return flat
        centre = self.outline().mean(0) @ self.rotation[:, :2].T + self.translation
        return self.wrap.roll(flat, self.rotation[:, 2], centre)

    def outline(self, samples: int = 16) -> np.ndarray:
        """(M, 2) the outline as a polygon, `samples` points per curved edge."""
        return np.concatenate([e.points(np.linspace(0, 1, 2 if isinstance(e, Line) else samples + 1))[:-1]
                               for e in self.edges])

    @property
    def area(self) -> float:
        """Signed area of the outline, m² (> 0 counter-clockwise)."""
        return polygon_area(self.outline(DENSE))

    def locate(self, point) -> tuple[int, float, float]:
        """Where a point lies on the outline: (edge index, fraction of its arc length, distance
        from the point to the outline, m)."""
        point = _vec2(point, "a point on the outline")
        best = (0, 0.0, np.inf)
        for k, edge in enumerate(self.edges):
            p, s = edge._dense()
            d = np.diff(p, axis=0)
            t = np.clip(np.sum((point - p[:-1]) * d, 1) / np.maximum(np.sum(d * d, 1), 1e-300), 0.0, 1.0)
            gap = np.linalg.norm(p[:-1] + t[:, None] * d - point, axis=1)
            i = int(np.argmin(gap))
            if gap[i] < best[2]:
                best = (k, float((s[i] + t[i] * (s[i + 1] - s[i])) / s[-1]), float(gap[i]))
        return best


def check_panel(name: str, panel: Panel) -> None:
    """Raise `PatternError` if the panel's outline is not a simple closed loop, or its
    cylinder cannot roll it."""
    edges = panel.edges
    if len(edges) < 2:
        raise PatternError(f"panel {name!r}: an outline needs at least two edges, got {len(edges)}")
    if panel.wrap is not None:
        try:
            panel.place(edges[0].start[None])
        except PatternError as err:
            raise PatternError(f"panel {name!r}: {err}") from None
    size = max(float(np.max(np.ptp(panel.outline(), axis=0))), 1e-300)
    for k, edge in enumerate(edges):
        nxt = edges[(k + 1) % len(edges)]
        gap = float(np.linalg.norm(edge.end - nxt.start))
        if gap > 1e-6 * size:
            raise PatternError(f"panel {name!r}: edge {k} ends {gap:.3g} m away from where edge "
                               f"{(k + 1) % len(edges)} starts (the outline must be a closed loop)")
        if edge.length <= 1e-9 * size:
            raise PatternError(f"panel {name!r}: edge {k} has zero length")
    if abs(panel.area) <= 1e-9 * size**2:
        raise PatternError(f"panel {name!r}: the outline encloses no area")
    from ..mesh import _self_intersection

    # Curved edges sampled finely: a crossing of the polylines is a crossing of the curves
    # (up to the sampling), and it names the edges at fault.
    owner = np.concatenate([np.full(1 if isinstance(e, Line) else 64, k) for k, e in enumerate(edges)])
    crossing = _self_intersection(panel.outline(64))
    if crossing is not None:
        i, j = int(owner[crossing[0]]), int(owner[crossing[1]])
        which = f"edges {min(i, j)} and {max(i, j)}" if i != j else f"edge {i}"
        raise PatternError(f"panel {name!r}: the outline intersects itself ({which} cross)")
    _check_folds(name, panel, size)


def _segments_cross(p, q, r, s, tol) -> bool:
    """Whether the closed segments pq and rs meet (touching counts)."""
    d1, d2 = q - p, s - r
    o1, o2 = _cross(d1, r - p), _cross(d1, s - p)
    o3, o4 = _cross(d2, p - r), _cross(d2, q - r)
    if o1 * o2 < -tol and o3 * o4 < -tol:
        return True
    near = lambda a, b, c: np.linalg.norm(c - a - np.clip(np.dot(c - a, b - a) / max(np.dot(b - a, b - a), 1e-300),
                                                              0, 1) * (b - a)) <= np.sqrt(tol)
    return near(p, q, r) or near(p, q, s) or near(r, s, p) or near(r, s, q)


def _check_folds(name: str, panel: Panel, size: float) -> None:
    """Folds run straight across the panel from outline to outline and meet no other fold;
    tacks join points of the outline."""
    from matplotlib.path import Path

    ring = panel.outline(64)
    tol = (1e-6 * size) ** 2
    def off(point) -> float:  # how far the point is off the outline, if beyond round-off
        gap = panel.locate(point)[2]
        return gap if gap > 1e-6 * size else 0.0

    for k, fold in enumerate(panel.folds):
        for which, point in (("start", fold.start), ("end", fold.end)):
            if gap := off(point):
                raise PatternError(f"panel {name!r}: fold {k}'s {which} is {gap:.3g} m off the outline "
                                   "(a fold runs from outline to outline)")
        if np.linalg.norm(fold.end - fold.start) <= 1e-6 * size:
            raise PatternError(f"panel {name!r}: fold {k} has zero length")
        inner = fold.start + np.linspace(0.02, 0.98, 49)[:, None] * (fold.end - fold.start)
        if not Path(ring).contains_points(inner).all() or min(panel.locate(q)[2] for q in inner[::4]) <= 1e-6 * size:
            raise PatternError(f"panel {name!r}: fold {k} leaves the panel (it must run inside the outline)")
        for j, other in enumerate(panel.folds[:k]):
            if _segments_cross(fold.start, fold.end, other.start, other.end, tol):
                raise PatternError(f"panel {name!r}: folds {j} and {k} cross or touch")
    for k, (a, b) in enumerate(panel.tacks):
        for point in (a, b):
            if gap := off(point):
                raise PatternError(f"panel {name!r}: tack {k}'s point {tuple(np.round(point, 6))} is {gap:.3g} m "
                                   "off the outline")


def knife_pleat(panel: Panel, at, depth: float, *, direction=(0.0, 1.0), towards: int = 1,
                stitched: bool = True, angle: float = math.pi, width: float = CREASE_WIDTH) -> Panel:
    """The panel with a knife pleat added: its outer fold along the line through `at`
    ((2,) m, in (u, v)) in `direction`, across the whole panel; its inner fold `depth` (m)
    to the side `towards` (+1: to the right of `direction`, −1: to the left). The cloth
    between the outer fold and the line 2 × depth away folds under it, so the panel
    narrows by 2 × depth. Pressed at `angle` (mountain at the outer fold, valley at the
    inner one, seen from the front).

    `stitched`: tack the pleat's three layers together across its top, the outline where
    `direction` points to (a skirt's waist, for `direction` from hem to waist): the outer
    fold to the line 2 × depth away, which lies under it, and the inner fold to the line
    `depth` before the outer fold, which lies over it."""
    if not (np.isfinite(depth) and depth > 0):
        raise PatternError(f"a pleat's depth must be a positive length in metres, got {depth}")
    if towards not in (1, -1):
        raise PatternError(f"a pleat's side must be +1 (right) or -1 (left), got {towards!r}")
    at = _vec2(at, "a pleat's position")
    d = _vec2(direction, "a pleat's direction")
    if np.linalg.norm(d) == 0:
        raise PatternError("a pleat's direction must not be zero")
    d = d / np.linalg.norm(d)
    side = towards * np.array([d[1], -d[0]])
    ends = {k: _across(panel, at + k * depth * side, d) for k in ((-1, 0, 1, 2) if stitched else (0, 1, 2))}
    folds = (Fold(*ends[0], angle=-angle, width=width), Fold(*ends[1], angle=angle, width=width))
    tacks = ((ends[0][1], ends[2][1]), (ends[1][1], ends[-1][1])) if stitched else ()
    return replace(panel, folds=panel.folds + folds, tacks=panel.tacks + tacks)


def _across(panel: Panel, point: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the line through `point` along `direction` leaves the outline: (back, ahead)."""
    ring = panel.outline(DENSE)
    a, b = ring, np.roll(ring, -1, 0)
    normal = np.array([-direction[1], direction[0]])
    sa, sb = (a - point) @ normal, (b - point) @ normal
    hit = (sa * sb <= 0) & (sa != sb)
    t = sa[hit] / (sa[hit] - sb[hit])
    points = a[hit] + t[:, None] * (b[hit] - a[hit])
    along = (points - point) @ direction
    if not ((along < 0).any() and (along > 0).any()):
        raise PatternError(f"a fold line through {tuple(np.round(point, 4))} m does not cross the panel")
    return points[along < 0][np.argmax(along[along < 0])], points[along > 0][np.argmin(along[along > 0])]


# ------------------------------------------------------------------------------ stitches
@dataclass(frozen=True)
class SeamSide:
    """A stretch of one panel edge: from `start` to `end`, fractions of its arc length."""

    panel: str
    edge: int
    start: float = 0.0
    end: float = 1.0


@dataclass(frozen=True)
class Stitch:
    """Two edge stretches sewn together, point by point at equal fractions of their lengths.

    Attributes:
        a, b: the two sides.
        reverse: a's start meets b's end (the default, GarmentCode's: two outlines sewn
            right side to right side run opposite ways along the seam); False: a's start
            meets b's start (GarmentCode's "right_wrong").
    """

    a: SeamSide
    b: SeamSide
    reverse: bool = True

    @property
    def is_dart(self) -> bool:
        """A same-panel stitch: the two legs of a dart (or a pleat's fold sewn across)."""
        return self.a.panel == self.b.panel


def dart(panel: str, leg_in: int, leg_out: int) -> Stitch:
    """The stitch closing a dart of `panel`: its outline runs along edge `leg_in` to the
    dart's tip and back out along edge `leg_out`; the legs are sewn from the tip outwards."""
    return Stitch(SeamSide(panel, leg_in), SeamSide(panel, leg_out), reverse=True)


# ------------------------------------------------------------------------------ pattern
@dataclass(frozen=True, eq=False)
class Pattern:
    """A garment's sewing pattern: named panels and the stitches between them.

    Attributes:
        panels: {name: Panel}, in order.
        stitches: the stitches (seams between panels, darts within one).
        name: the garment's name.
    """

    panels: dict[str, Panel]
    stitches: tuple[Stitch, ...] = ()
    name: str = "garment"

    def __post_init__(self):
        object.__setattr__(self, "panels", dict(self.panels))
        object.__setattr__(self, "stitches", tuple(self.stitches))

    @property
    def darts(self) -> tuple[Stitch, ...]:
        """The same-panel stitches."""
        return tuple(s for s in self.stitches if s.is_dart)

    def edge(self, side: SeamSide) -> Edge:
        """The edge a stitch side sews."""
        return self.panels[side.panel].edges[side.edge]

    def side_length(self, side: SeamSide) -> float:
        """Arc length of a stitch side, m."""
        return self.edge(side).length * abs(side.end - side.start)

    def validate(self, length_tolerance: float = SEAM_EASE) -> "Pattern":
        """Check every panel and stitch; return the pattern or raise `PatternError`.

        Args:
            length_tolerance: largest relative difference between the lengths of two
                stitched stretches, |a − b| / max(a, b) (see `SEAM_EASE`)."""
        if not self.panels:
            raise PatternError("the pattern has no panels")
        for name, panel in self.panels.items():
            check_panel(name, panel)
        used: dict[tuple[str, int], list[tuple[float, float, int]]] = {}
        for k, stitch in enumerate(self.stitches):
            for side in (stitch.a, stitch.b):
                if side.panel not in self.panels:
                    raise PatternError(f"stitch {k}: unknown panel {side.panel!r} "
                                       f"(panels: {', '.join(self.panels)})")
                n_edges = len(self.panels[side.panel].edges)
                if not (isinstance(side.edge, (int, np.integer)) and 0 <= side.edge < n_edges):
                    raise PatternError(f"stitch {k}: panel {side.panel!r} has edges 0–{n_edges - 1}, "
                                       f"not {side.edge!r}")
                if not (0.0 <= side.start <= 1.0 and 0.0 <= side.end <= 1.0 and side.start != side.end):
                    raise PatternError(f"stitch {k}: the stretch of {side.panel!r} edge {side.edge} must run "
                                       f"between two different fractions in [0, 1], got {side.start}–{side.end}")
                lo, hi = sorted((side.start, side.end))
                for lo2, hi2, other in used.get((side.panel, side.edge), []):
                    if lo < hi2 - 1e-9 and lo2 < hi - 1e-9:
                        raise PatternError(f"stitches {other} and {k} both sew {side.panel!r} edge {side.edge}")
                used.setdefault((side.panel, side.edge), []).append((lo, hi, k))
            la, lb = self.side_length(stitch.a), self.side_length(stitch.b)
            if abs(la - lb) > length_tolerance * max(la, lb):
                raise PatternError(
                    f"stitch {k}: {stitch.a.panel!r} edge {stitch.a.edge} ({100 * la:.2f} cm) and "
                    f"{stitch.b.panel!r} edge {stitch.b.edge} ({100 * lb:.2f} cm) differ by more than "
                    f"{100 * length_tolerance:g} %")
        return self
