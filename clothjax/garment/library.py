"""The garments shipped with clothjax: drafts of sewing patterns from body measurements.

Each draft builds a `Pattern` from a few measurements (m; defaults: the built-in
`Mannequin`'s average adult) and places its panels flat around that body, front panels
at −y and back panels at +y, each facing away from the body, a few centimetres off the
skin. The package ships each draft at the default measurements as a GarmentCode
specification (`clothjax/garment/patterns/<name>_specification.json`, written by
`write_shipped`; `tests/test_garment_library.py` checks that the files are the drafts'
output), so the files are ordinary pattern files that GarmentCode's tools read.

- `a_line_skirt`: front and back panels, an A-line flare from the hips, two waist darts
  in each panel (deeper at the back), side seams.
- `t_shirt`: front and back bodices (neckline, sloped shoulders, straight armholes) and
  two short sleeves, each in a front and a back half along the arm.
- `dress`: a sheath dress, bodice and skirt cut in one: bust darts from the side seams
  in front, waist darts front and back.
- `pleated_skirt`: the A-line skirt with a knife pleat let into each panel on either side
  between the darts and the side seams (facing the side seam, pressed from waist to hem,
  tacked across the waist): folded, each panel is the A-line skirt's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .garmentcode import read_garmentcode, write_garmentcode
from .mannequin import _LEVELS
from .pattern import CubicBezier, Edge, Line, Panel, Pattern, QuadraticBezier, SeamSide, Stitch, dart, knife_pleat

SHIPPED = ("skirt", "shirt", "dress", "pleated_skirt")
"""Names of the shipped garments (`clothjax garment NAME`)."""

PATTERNS = Path(__file__).parent / "patterns"
"""Folder of the shipped pattern files."""

# Panels face away from the body: the front's material (u, v) runs along (x, z), its normal −y;
# the back's along (−x, z), normal +y (seen from behind, u still runs to the wearer's right).
FRONT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
BACK = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def _loop(points, curves=None, labels=None) -> tuple[Edge, ...]:
    """A closed outline through `points` (K, 2); `curves[k]` gives edge k's control
    point(s): one (a quadratic Bézier) or two (a cubic); absent: a straight line."""
    points = [np.asarray(p, dtype=np.float64) for p in points]
    curves, labels = curves or {}, labels or {}
    edges = []
    for k, start in enumerate(points):
        end = points[(k + 1) % len(points)]
        c = curves.get(k)
        label = labels.get(k, "")
        if c is None:
            edges.append(Line(start, end, label=label))
        elif len(c) == 1:
            edges.append(QuadraticBezier(start, end, c[0], label=label))
        else:
            edges.append(CubicBezier(start, end, np.asarray(c), label=label))
    return tuple(edges)


def _levels(height: float) -> dict[str, float]:
    return {name: fraction * height for name, fraction in _LEVELS.items()}


def _depth(girth: float) -> float:
    """Half the depth (front to back) of a body section of this girth, m (an ellipse of the
    mannequin's hip proportions: where the flat panels are placed, not a fit)."""
    from .mannequin import _ASPECT, _ellipse_axes

    return _ellipse_axes(girth, _ASPECT["hips"])[1]


def _check(**values):
    for name, v in values.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive length in metres, got {v}")


def _mirrored(edge: Edge) -> Edge:
    """The edge mirrored in u (u → −u) and run backwards (so a mirrored outline stays
    counter-clockwise)."""
    flip = lambda p: np.array([-p[0], p[1]])
    if isinstance(edge, QuadraticBezier):
        out = QuadraticBezier(flip(edge.start), flip(edge.end), flip(edge.control), label=edge.label)
    elif isinstance(edge, CubicBezier):
        out = CubicBezier(flip(edge.start), flip(edge.end), np.array([flip(c) for c in edge.controls]), label=edge.label)
    else:
        out = Line(flip(edge.start), flip(edge.end), label=edge.label)
    return out.reversed()


def _back(edges: tuple[Edge, ...]) -> tuple[Edge, ...]:
    """A front outline drawn in world (x, z) as the back panel's: u = −x (see `BACK`)."""
    return tuple(_mirrored(e) for e in reversed(edges))


def _edge(panel: Panel, label: str) -> int:
    return next(k for k, e in enumerate(panel.edges) if e.label == label)


def _seam(panels: dict, a: tuple[str, str], b: tuple[str, str]) -> Stitch:
    """The stitch between the edges labelled a = (panel, label) and b (run opposite ways)."""
    return Stitch(SeamSide(a[0], _edge(panels[a[0]], a[1])), SeamSide(b[0], _edge(panels[b[0]], b[1])))


def _skirt_panel(waist: float, hips: float, hip_drop: float, length: float, flare: float,
                 dart_depth: float, pleat_at: float = 0.0, pleat_depth: float = 0.0) -> tuple[Edge, ...]:
    """One skirt panel in the front view (x, z − waist height): waist on v = 0, hem at
    v = −length, its quarter of `waist` at the waist and of `hips` at the hips; the side
    seams take 30 % of the difference, two darts the rest. Edges are labelled: "hem",
    "right_side", "waist_right", "dart_right_in", "dart_right_out", "waist_centre",
    "dart_left_in", "dart_left_out", "waist_left", "left_side". With a `pleat_depth`, a strip
    twice that wide is let in at u = ±`pleat_at` (the outline beyond moves outwards), for
    the knife pleats that fold it away again."""
    half_hip, half_waist = hips / 2, waist / 2
    suppression = half_hip - half_waist
    side = 0.3 * suppression / 2  # each side seam's inward curve at the waist
    dart_width = (suppression - 2 * side) / 2
    top = half_hip / 2 - side  # the waist corner's u
    below = length - hip_drop
    slope = math.tan(math.radians(flare))
    hem = half_hip / 2 + below * slope
    controls = [(half_hip / 2 + 0.4 * below * slope, -hip_drop - 0.35 * below), (half_hip / 2, -0.45 * hip_drop)]
    centre = 0.24 * half_hip  # the darts a quarter of the way from the centre to the side
    points = [(-hem, -length), (hem, -length), (top, 0.0)]
    for c in (centre, -centre):
        points += [(c + dart_width / 2, 0.0), (c, -dart_depth), (c - dart_width / 2, 0.0)]
    points.append((-top, 0.0))
    labels = ["hem", "right_side", "waist_right", "dart_right_in", "dart_right_out", "waist_centre",
              "dart_left_in", "dart_left_out", "waist_left", "left_side"]
    let_in = lambda p: (p[0] + math.copysign(2 * pleat_depth, p[0]) * (abs(p[0]) > pleat_at), p[1])
    if pleat_depth:
        points, controls = [let_in(p) for p in points], [let_in(c) for c in controls]
    left = [(-c[0], c[1]) for c in controls[::-1]]
    return _loop(points, {1: controls, 9: left}, dict(enumerate(labels)))


def _darts(panels: dict, name: str, *which: str) -> list[Stitch]:
    """The stitches closing the darts "dart_<which>_in/out" of a panel."""
    panel = panels[name]
    return [dart(name, _edge(panel, f"dart_{w}_in"), _edge(panel, f"dart_{w}_out")) for w in which]


def _skirt(waist: float, hips: float, height: float, length: float, flare: float, ease: float,
           offset: float, prefix: str = "", pleat_depth: float = 0.0) -> tuple[dict, list[Stitch]]:
    """The panels "<prefix>front" and "<prefix>back" of a skirt, placed around the body
    with the waist at the body's waist, and their darts and side seams; with a
    `pleat_depth` (m), a knife pleat let in on either side between the dart and the side seam."""
    if not 0 <= flare < 45:
        raise ValueError(f"flare must be 0–45 degrees, got {flare}")
    z = _levels(height)
    hip_drop = z["waist"] - z["hips"]
    y = _depth(hips) + offset
    panels, stitches = {}, []
    for part, depth, side in (("front", 0.09, -1.0), ("back", 0.13, 1.0)):
        cut = (waist + ease, hips + 2 * ease, hip_drop, length, flare, depth * height / 1.72)
        edges = _skirt_panel(*cut)
        if pleat_depth:  # the pleats halfway between the darts' outer legs and the waist's corners
            at = 0.5 * (edges[2].start[0] + edges[2].end[0])
            edges = _skirt_panel(*cut, at, pleat_depth)
        edges = edges if part == "front" else _back(edges)
        name = prefix + part
        panel = Panel(edges, FRONT if part == "front" else BACK, (0.0, side * y, z["waist"] + 0.01), label="skirt")
        for u, towards in ((at, 1), (-at, -1)) if pleat_depth else ():
            panel = knife_pleat(panel, (u, -length / 2), pleat_depth, towards=towards)
        panels[name] = panel
        stitches += _darts(panels, name, "right", "left")
    stitches += [_seam(panels, (prefix + "front", f"{s}_side"), (prefix + "back", f"{s}_side")) for s in ("right", "left")]
    return panels, stitches


def a_line_skirt(*, waist: float = 0.76, hips: float = 0.99, height: float = 1.72, length: float = 0.55,
                 flare: float = 8.0, ease: float = 0.02, offset: float = 0.04) -> Pattern:
    """An A-line skirt: front and back panels, two waist darts in each, side seams.

    Args:
        waist, hips: the body's girths, m (the skirt's are `ease` larger at the waist,
            twice that at the hips).
        height: the body's height, m (places the waist and hips as the mannequin's).
        length: waist to hem, m.
        flare: the side seams' angle below the hips, degrees.
        offset: the flat panels' distance from the body's hips, m."""
    _check(waist=waist, hips=hips, height=height, length=length, offset=offset)
    panels, stitches = _skirt(waist, hips, height, length, flare, ease, offset)
    return Pattern(panels, tuple(stitches), name="skirt").validate()


def pleated_skirt(*, waist: float = 0.76, hips: float = 0.99, height: float = 1.72, length: float = 0.55,
                  flare: float = 8.0, ease: float = 0.02, offset: float = 0.04, pleat_depth: float = 0.03) -> Pattern:
    """The A-line skirt (`a_line_skirt`, same arguments) with two knife pleats in each panel,
    `pleat_depth` m deep, between the darts and the side seams, facing the side seams,
    pressed from waist to hem and tacked across the waist."""
    _check(waist=waist, hips=hips, height=height, length=length, offset=offset, pleat_depth=pleat_depth)
    panels, stitches = _skirt(waist, hips, height, length, flare, ease, offset, pleat_depth=pleat_depth)
    return Pattern(panels, tuple(stitches), name="pleated_skirt").validate()


def t_shirt(*, bust: float = 0.92, height: float = 1.72, arm_pose_angle: float = 45.0, ease: float = 0.1,
            sleeve_length: float = 0.18, offset: float = 0.04) -> Pattern:
    """A T-shirt: front and back bodices, and two short sleeves, each a front and a back half.

    The shoulders are dropped: each bodice's armhole is a straight line across the arm
    (perpendicular to it, for arms `arm_pose_angle` degrees below the horizontal, as the
    mannequin's), and the sleeves are straight tubes along the arm from there.

    Args:
        bust: the body's bust girth, m (the shirt's chest is `ease` larger).
        height: the body's height, m.
        sleeve_length: along the arm, m."""
    _check(bust=bust, height=height, ease=ease, sleeve_length=sleeve_length, offset=offset)
    if not 20.0 <= arm_pose_angle <= 70.0:
        raise ValueError(f"arm_pose_angle must be 20–70 degrees for this draft, got {arm_pose_angle}")
    z = _levels(height)
    k = height / 1.72
    angle = math.radians(arm_pose_angle)
    along = np.array([math.cos(angle), -math.sin(angle)])  # down the arm, in the front view (x, z)
    across = np.array([math.sin(angle), math.cos(angle)])  # up and out, perpendicular to it
    half = (bust + ease) / 4
    hem = (half + 0.01, z["hips"] + 0.03 * k)
    underarm = np.array([half - 0.02 * k, z["bust"] - 0.075 * k])
    tip = underarm + 0.2 * k * across  # the dropped shoulder's end
    neck = np.array([0.075 * k, z["neck"] + 0.02 * k])

    def bodice(neck_depth: float) -> tuple[Edge, ...]:
        pts = [(-hem[0], hem[1]), hem, underarm, tip, neck, (-neck[0], neck[1]), (-tip[0], tip[1]),
               (-underarm[0], underarm[1])]
        low = neck[1] - neck_depth
        return _loop(pts, {4: [(0.6 * neck[0], low), (-0.6 * neck[0], low)]},
                     {0: "hem", 1: "right_side", 2: "right_armhole", 3: "right_shoulder", 4: "neckline",
                      5: "left_shoulder", 6: "left_armhole", 7: "left_side"})

    front, back = bodice(0.09 * k), _back(bodice(0.025 * k))
    sleeve = _loop([underarm, underarm + sleeve_length * along, tip + sleeve_length * along, tip],
                   labels={0: "under", 1: "cuff", 2: "top", 3: "cap"})
    left = _back(sleeve)  # the left arm's sleeve in the front view: the right one mirrored in x
    y_front = -(_depth(bust) + 0.012 * k + offset)
    y_back = _depth(bust) + offset
    panels = {
        "front": Panel(front, FRONT, (0.0, y_front, 0.0), label="body"),
        "back": Panel(back, BACK, (0.0, y_back, 0.0), label="body"),
        "right_sleeve_front": Panel(sleeve, FRONT, (0.0, y_front, 0.0), label="sleeve"),
        "right_sleeve_back": Panel(_back(sleeve), BACK, (0.0, y_back, 0.0), label="sleeve"),
        "left_sleeve_front": Panel(left, FRONT, (0.0, y_front, 0.0), label="sleeve"),
        "left_sleeve_back": Panel(_back(left), BACK, (0.0, y_back, 0.0), label="sleeve"),
    }
    # `_back` keeps the front view's labels: "right_*" edges lie at x > 0 on both panels.
    stitches = [_seam(panels, ("front", f"{side}_{seam}"), ("back", f"{side}_{seam}"))
                for side in ("right", "left") for seam in ("side", "shoulder")]
    stitches += [_seam(panels, (part, f"{side}_armhole"), (f"{side}_sleeve_{part}", "cap"))
                 for side in ("right", "left") for part in ("front", "back")]
    for side in ("right", "left"):
        for seam in ("under", "top"):
            stitches.append(_seam(panels, (f"{side}_sleeve_front", seam), (f"{side}_sleeve_back", seam)))
    return Pattern(panels, tuple(stitches), name="shirt").validate()


def _bodice(waist_points: list, side_top: tuple, underarm: tuple, tip: tuple, neck: tuple, neck_depth: float,
            dart_depth: float, bust_dart: tuple | None) -> tuple[Edge, ...]:
    """A sleeveless bodice in the front view (x, z − waist height), its waist along
    `waist_points` (left to right, with two darts opening down, as a skirt's waist read
    the other way), side seams up to `underarm`, armholes curving in below the arm to the
    shoulder `tip`, shoulders to the `neck` point. `bust_dart` = (lower, upper, apex): a
    dart cut into each side seam between heights lower and upper, pointing at apex (x, z)."""
    points, labels = [], {}

    def add(point, label):
        labels[len(points)] = label
        points.append(np.asarray(point, dtype=np.float64))

    names = ["waist_left", "dart_left_in", "dart_left_out", "waist_centre", "dart_right_in", "dart_right_out",
             "waist_right"]
    for p, name in zip(waist_points[:-1], names):
        tip_up = name.endswith("_out")  # the point before a dart's out leg is its tip
        add((p[0], dart_depth) if tip_up else p, name)
    side = np.array(side_top)
    start = np.array(waist_points[-1])
    if bust_dart is not None:
        lower, upper, apex = bust_dart
        at = lambda v: start + (side - start) * (v / side[1])
        add(start, "right_side_lower")
        add(at(lower), "dart_bust_right_in")
        add(apex, "dart_bust_right_out")
        add(at(upper), "right_side_upper")
    else:
        add(start, "right_side")
    add(underarm, "right_armhole")
    # the armhole's control point: in and down from the chord, so the edge passes below the arm
    armhole = (0.42 * underarm[0] + 0.2 * tip[0], 0.55 * underarm[1] + 0.45 * tip[1] - 0.12 * (tip[1] - underarm[1]))
    curves = {len(points) - 1: [armhole]}
    add(tip, "right_shoulder")
    add(neck, "neckline")
    low = neck[1] - neck_depth
    curves[len(points) - 1] = [(0.6 * neck[0], low), (-0.6 * neck[0], low)]
    add((-neck[0], neck[1]), "left_shoulder")
    add((-tip[0], tip[1]), "left_armhole")
    curves[len(points) - 1] = [(-armhole[0], armhole[1])]
    if bust_dart is not None:
        lower, upper, apex = bust_dart
        flip = lambda p: (-p[0], p[1])
        add((-underarm[0], underarm[1]), "left_side_upper")
        add(flip(at(upper)), "dart_bust_left_in")
        add((-apex[0], apex[1]), "dart_bust_left_out")
        add(flip(at(lower)), "left_side_lower")
    else:
        add((-underarm[0], underarm[1]), "left_side")
    return _loop(points, curves, labels)


def dress(*, bust: float = 0.92, waist: float = 0.76, hips: float = 0.99, height: float = 1.72,
          skirt_length: float = 0.55, flare: float = 5.0, ease: float = 0.02, offset: float = 0.04) -> Pattern:
    """A sleeveless sheath dress: bodice and skirt panels, front and back, joined at the
    waist; waist darts through bodice and skirt (front and back), bust darts from the
    front's side seams. The armholes are cut deep, below the mannequin's posed arms.

    Args:
        bust, waist, hips: the body's girths, m (the dress is `ease` larger at the waist).
        height: the body's height, m.
        skirt_length: waist to hem, m.
        flare: the skirt's side seams' angle below the hips, degrees."""
    _check(bust=bust, waist=waist, hips=hips, height=height, skirt_length=skirt_length, offset=offset)
    k = height / 1.72
    z = _levels(height)
    panels, stitches = _skirt(waist, hips, height, skirt_length, flare, ease, offset, prefix="skirt_")
    y_bodice = _depth(bust) + offset
    for part, side, neck_depth, dart_depth, bust_dart, notch in (
            ("front", -1.0, 0.10, 0.11, (0.025, 0.045, (0.165, 0.06)), 0.0),
            ("back", 1.0, 0.03, 0.15, None, 0.02)):
        skirt = panels[f"skirt_{part}"]
        edges = skirt.edges if part == "front" else _back(skirt.edges)  # read in the front view
        by_label = {e.label: e for e in edges}  # `_back` keeps the labels
        waist_edges = [by_label[n] for n in ("waist_left", "dart_left_out", "dart_left_in", "waist_centre",
                                             "dart_right_out", "dart_right_in", "waist_right")]
        # the skirt's waist runs right to left: its edges' ends, read backwards
        waist_points = [e.end for e in waist_edges] + [waist_edges[-1].start]
        waist_points = [(p[0], 0.0) for p in waist_points]
        side_top = (waist_points[-1][0] - 0.004 * k, (0.07 - notch) * k)
        outline = _bodice(waist_points, side_top, side_top, (0.155 * k, 0.345 * k), (0.075 * k, 0.37 * k),
                          neck_depth * k, dart_depth * k, None if bust_dart is None else
                          (bust_dart[0] * k, bust_dart[1] * k, (bust_dart[2][0] * k, bust_dart[2][1] * k)))
        name = f"bodice_{part}"
        panels[name] = Panel(outline if part == "front" else _back(outline), FRONT if part == "front" else BACK,
                             (0.0, side * y_bodice, z["waist"] + 0.01), label="body")
        stitches += _darts(panels, name, "right", "left")
        if bust_dart is not None:
            stitches += _darts(panels, name, "bust_right", "bust_left")
        stitches += [_seam(panels, (name, w), (f"skirt_{part}", w)) for w in ("waist_left", "waist_centre", "waist_right")]
    stitches += [_seam(panels, ("bodice_front", f"{s}_shoulder"), ("bodice_back", f"{s}_shoulder"))
                 for s in ("right", "left")]
    # the front's side seam is cut by its bust dart: its two stretches sew onto the back's one
    for s in ("right", "left"):
        front, back = panels["bodice_front"], panels["bodice_back"]
        lower, upper = (front.edges[_edge(front, f"{s}_side_{p}")].length for p in ("lower", "upper"))
        f = lower / (lower + upper)
        b = _edge(back, f"{s}_side")
        back_runs_up = back.edges[b].start[1] < back.edges[b].end[1]
        lo, hi = ((0.0, f), (f, 1.0)) if back_runs_up else ((1.0 - f, 1.0), (0.0, 1.0 - f))
        stitches.append(Stitch(SeamSide("bodice_front", _edge(front, f"{s}_side_lower")), SeamSide("bodice_back", b, *lo)))
        stitches.append(Stitch(SeamSide("bodice_front", _edge(front, f"{s}_side_upper")), SeamSide("bodice_back", b, *hi)))
    return Pattern(panels, tuple(stitches), name="dress").validate()


DRAFTS = {"skirt": a_line_skirt, "shirt": t_shirt, "dress": dress, "pleated_skirt": pleated_skirt}
"""The draft of each shipped garment."""


def shipped(name: str) -> Pattern:
    """A shipped garment's pattern, read from its file (see `SHIPPED`)."""
    if name not in SHIPPED:
        raise ValueError(f"unknown garment {name!r}: the shipped garments are {', '.join(SHIPPED)}")
    return read_garmentcode(PATTERNS / f"{name}_specification.json")


def write_shipped(folder: str | Path = PATTERNS) -> list[Path]:
    """Write every shipped garment's draft (default measurements) as a GarmentCode file."""
    folder = Path(folder)
    return [write_garmentcode(draft(), folder / f"{name}_specification.json") for name, draft in DRAFTS.items()]
