"""Sewing patterns: edges, GarmentCode files, meshing matched along stitches, sewing."""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import garment as G

DATA = Path(__file__).parent / "data" / "garmentcode"


def rectangle_panel(width, height, **placement):
    corners = [(0, 0), (width, 0), (width, height), (0, height)]
    return G.Panel(tuple(G.Line(corners[k], corners[(k + 1) % 4]) for k in range(4)), **placement)


# ------------------------------------------------------------------------------ edges
def test_edge_lengths_and_arc_length_sampling():
    line = G.Line((0, 0), (3, 4))
    assert line.length == pytest.approx(5.0)
    # a quadratic whose control point is on the chord's midpoint is the chord
    assert G.QuadraticBezier((0, 0), (2, 0), (1, 0)).length == pytest.approx(2.0, rel=1e-9)
    # a cubic approximating a quarter circle (k = 0.5523) is within 0.03 % of its length
    k = 4 / 3 * (math.sqrt(2) - 1)
    quarter = G.CubicBezier((1, 0), (0, 1), [(1, k), (k, 1)])
    assert quarter.length == pytest.approx(math.pi / 2, rel=3e-4)
    p = quarter.at_lengths(np.linspace(0, 1, 9))
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.ptp(steps) < 1e-3 * steps.mean()  # even in arc length, not in the parameter
    # reversing keeps the curve
    back = quarter.reversed()
    np.testing.assert_allclose(back.points(np.array([0.25]))[0], quarter.points(np.array([0.75]))[0], atol=1e-12)


@pytest.mark.parametrize("large_arc", [False, True])
@pytest.mark.parametrize("bulge_right", [False, True])
def test_arc_follows_svg_flags(large_arc, bulge_right):
    arc = G.Arc((0, 0), (2, 0), 2.0, large_arc=large_arc, bulge_right=bulge_right)
    p = arc.points(np.linspace(0, 1, 33))
    np.testing.assert_allclose(np.linalg.norm(p - arc.centre, axis=1), 2.0, atol=1e-12)
    np.testing.assert_allclose(p[[0, -1]], [[0, 0], [2, 0]], atol=1e-12)
    middle = p[16]
    assert (middle[1] < 0) == bulge_right  # right of start → end (+u) is −v
    small = 2 * math.asin(0.5)
    assert arc.length == pytest.approx(2.0 * (2 * math.pi - small if large_arc else small))
    np.testing.assert_allclose(arc.reversed().points(np.array([0.3]))[0], arc.points(np.array([0.7]))[0], atol=1e-12)


# ------------------------------------------------------------------------------ GarmentCode files
def test_reads_garmentcode_flare_skirt_in_z_up_metres():
    p = G.read_garmentcode(DATA / "flare_skirt_specification.json")
    assert p.name == "flare_skirt"
    assert list(p.panels) == ["wb_back", "skirt_back", "skirt_front", "wb_front"]
    assert len(p.stitches) == 6 and not p.darts
    front = p.panels["skirt_front"]
    hem, waist = front.edges[1], front.edges[3]
    assert isinstance(hem, G.Arc) and isinstance(waist, G.Arc)
    # a circle-skirt sector: hem and waist arcs are concentric, both sweep 135°
    np.testing.assert_allclose(hem.centre, waist.centre, atol=1e-9)
    np.testing.assert_allclose(hem.centre, [0.16, 0.06849], atol=2e-5)
    assert abs(math.degrees(hem.sweep)) == pytest.approx(135.0, abs=0.01)
    assert waist.length == pytest.approx(0.4217, abs=1e-4)
    # placed around the body: y-up cm (x, y, z) → z-up m (x, −z, y); the front faces −y
    np.testing.assert_allclose(front.translation, [-0.16533921975290742, -0.175, 1.0434806298093756])
    assert front.place(front.outline()).mean(0)[1] < 0 < p.panels["skirt_back"].place(
        p.panels["skirt_back"].outline()).mean(0)[1]
    # the waistband sits above the skirt
    assert p.panels["wb_front"].translation[2] > front.translation[2]


def test_reads_curves_darts_and_right_wrong_stitches():
    dress = G.read_garmentcode(DATA / "dress_pencil_specification.json")
    assert len(dress.darts) == 4 and {d.a.panel for d in dress.darts} == {"skirt_back"}
    kinds = {type(e).__name__ for panel in dress.panels.values() for e in panel.edges}
    assert {"Line", "QuadraticBezier", "CubicBezier"} <= kinds
    lapel = G.read_garmentcode(DATA / "standing_lapel_specification.json")
    assert sum(not s.reverse for s in lapel.stitches) == 2  # the two "right_wrong" stitches
    legacy = G.read_garmentcode(DATA / "skirt_2_panels.json")  # curvature as a bare control point
    assert any(isinstance(e, G.QuadraticBezier) for panel in legacy.panels.values() for e in panel.edges)
    # the relative control point: (x, y) along and to the left of the chord, in chord lengths
    spec = json.loads((DATA / "dress_pencil_specification.json").read_text())
    raw = spec["pattern"]["panels"]["right_ftorso"]
    x, y = raw["edges"][1]["curvature"]["params"][0]
    s, e = (np.asarray(raw["vertices"][i]) / 100 for i in raw["edges"][1]["endpoints"])
    d = e - s
    np.testing.assert_allclose(dress.panels["right_ftorso"].edges[1].control, s + x * d + y * np.array([-d[1], d[0]]))


def test_reads_garmentcodes_shirt_hoodie_and_jumpsuit():
    """Three more of GarmentCode's own files, as they are: every stitch found, each panel
    placed where the file puts it (y-up cm → z-up m), every seam meshed with matched pairs."""
    shirt, hoodie, jumpsuit = (G.read_garmentcode(DATA / f"{name}_specification.json")
                               for name in ("shirt_mean", "hoody_mean", "js_mean_all"))
    assert (len(shirt.panels), len(shirt.stitches), len(shirt.darts)) == (8, 18, 0)
    assert (len(hoodie.panels), len(hoodie.stitches)) == (6, 12)
    assert (len(jumpsuit.panels), len(jumpsuit.stitches)) == (12, 57)
    assert len(jumpsuit.darts) == 12  # same-panel stitches: the trousers' and bodice's darts
    assert any(isinstance(e, G.Arc) for panel in hoodie.panels.values() for e in panel.edges)

    def centre(pattern, name):
        panel = pattern.panels[name]
        return panel.place(panel.outline()).mean(0)

    assert centre(hoodie, "left_hood")[2] > centre(hoodie, "left_ftorso")[2] + 0.2
    assert centre(jumpsuit, "pant_f_l")[2] < centre(jumpsuit, "left_ftorso")[2] - 0.4
    # the front faces −y, the wearer's left is +x, and the sleeves hang out along the arms
    assert centre(shirt, "left_ftorso")[1] < 0 < centre(shirt, "left_btorso")[1]
    assert centre(shirt, "left_sleeve_f")[0] > 0.25 > centre(shirt, "left_ftorso")[0] > 0
    assert centre(shirt, "right_sleeve_f")[0] < -0.25
    for pattern in (shirt, hoodie, jumpsuit):
        m = G.mesh_pattern(pattern, 0.03)
        assert set(np.unique(m.stitch[m.stitch >= 0])) == set(range(len(pattern.stitches)))
        # each pair joins a particle of each of the two panels its stitch names
        sewn = m.stitch >= 0
        names = np.asarray(m.panel_names)
        sides = np.array([[st.a.panel, st.b.panel] for st in pattern.stitches])[m.stitch[sewn]]
        ends = names[m.panel[m.seams[sewn]]]
        assert np.all((ends == sides).all(1) | (ends == sides[:, ::-1]).all(1)) and np.all(m.seam_length > 0)


def test_garmentcode_round_trip(tmp_path):
    p = G.read_garmentcode(DATA / "dress_pencil_specification.json")
    turn = np.array([[0.0, -1.0, 0.0], [0.6, 0.0, -0.8], [0.8, 0.0, 0.6]])  # about two axes at once
    panels = dict(p.panels)
    first = next(iter(panels))
    panels[first] = G.Panel(panels[first].edges, turn, panels[first].translation, grain=math.radians(45),
                            fabric="lining", label="body")
    stitches = p.stitches + (G.Stitch(G.SeamSide("skirt_front", 0, 0.0, 0.5), G.SeamSide("skirt_front", 9, 0.5, 1.0),
                                      reverse=False),)
    edited = G.Pattern(panels, stitches, name="edited")
    path = G.write_garmentcode(edited, tmp_path / "edited.json")
    assert [f.name for f in tmp_path.iterdir()] == ["edited.json"]  # no temporary left behind
    back = G.read_garmentcode(path, validate=False)
    assert back.name == "edited" and list(back.panels) == list(edited.panels)
    for name, panel in edited.panels.items():
        other = back.panels[name]
        np.testing.assert_allclose(other.rotation, panel.rotation, atol=1e-12)
        np.testing.assert_allclose(other.translation, panel.translation, atol=1e-12)
        assert (other.grain, other.fabric, other.label) == pytest.approx((panel.grain, panel.fabric, panel.label))
        for e0, e1 in zip(panel.edges, other.edges):
            assert type(e0) is type(e1) and e0.label == e1.label
            t = np.linspace(0, 1, 7)
            np.testing.assert_allclose(e1.points(t), e0.points(t), atol=1e-12)
    assert back.stitches == edited.stitches


@pytest.mark.parametrize("edit, message", [
    (lambda s: s["pattern"]["stitches"][0][0].update(panel="sleeve"), "stitch 0: unknown panel 'sleeve'"),
    (lambda s: s["pattern"]["stitches"][1][1].update(edge=9), "panel 'skirt_back' has edges 0–3, not 9"),
    (lambda s: s["pattern"]["stitches"].append([{"panel": "skirt_front", "edge": 0}, {"panel": "wb_back", "edge": 1}]),
     "stitches 0 and 6 both sew 'skirt_front' edge 0"),
    (lambda s: s["pattern"]["stitches"].append([{"panel": "skirt_front", "edge": 1}, {"panel": "wb_back", "edge": 0}]),
     "differ by more than 30 %"),
    (lambda s: s["pattern"]["panels"]["wb_back"]["vertices"].__setitem__(1, [-3.0, -6.0]), "intersects itself"),
    (lambda s: s["pattern"]["panels"]["wb_back"]["edges"][2].update(endpoints=[2, 7]), "index past"),
    (lambda s: s["pattern"]["panels"]["wb_back"]["edges"][1].update(curvature={"type": "spline", "params": []}),
     "unknown curvature type 'spline'"),
    (lambda s: s["properties"].update(units_in_meter=-1), "units_in_meter must be a positive number"),
    (lambda s: s["pattern"]["panels"]["wb_back"].update(translation=[0, float("nan"), 0]), "must be finite"),
])
def test_bad_patterns_name_what_is_wrong(tmp_path, edit, message):
    spec = json.loads((DATA / "flare_skirt_specification.json").read_text())
    edit(spec)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(spec))
    with pytest.raises(G.PatternError, match=message.replace("(", r"\(").replace(")", r"\)")):
        G.read_garmentcode(path)


def test_unreadable_files_give_one_line(tmp_path):
    with pytest.raises(G.PatternError, match="no such file"):
        G.read_garmentcode(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text('{"pattern": ')
    with pytest.raises(G.PatternError, match="not a readable JSON file"):
        G.read_garmentcode(tmp_path / "broken.json")
    (tmp_path / "other.json").write_text('{"vertices": []}')
    with pytest.raises(G.PatternError, match="not a GarmentCode specification"):
        G.read_garmentcode(tmp_path / "other.json")


def test_open_outline_is_rejected():
    edges = (G.Line((0, 0), (1, 0)), G.Line((1, 0), (1, 1)), G.Line((1, 1), (0, 0.9)))
    with pytest.raises(G.PatternError, match="panel 'p': edge 2 ends .* away from where edge 0 starts"):
        G.Pattern({"p": G.Panel(edges)}).validate()


# ------------------------------------------------------------------------------ meshing
@pytest.mark.parametrize("spacing", [0.03, 0.02])
def test_mesh_matches_particles_along_every_stitch(spacing):
    p = G.read_garmentcode(DATA / "dress_pencil_specification.json")
    m = G.mesh_pattern(p, spacing)
    assert m.cloth.n_particles == len(m.positions) == len(m.panel)
    assert len(m.cloth.boundary_loops()) == len(p.panels)  # every panel one piece, no holes
    for k, st in enumerate(p.stitches):
        pairs = m.seams[m.stitch == k]
        a, b = m.cloth.uv[pairs[:, 0]], m.cloth.uv[pairs[:, 1]]
        ea, eb = p.edge(st.a), p.edge(st.b)
        tip = st.is_dart and np.allclose(ea.end, eb.start)  # a dart's tip is one particle: no pair
        n = len(pairs) - 1 + tip  # segments along the stitch
        assert n >= math.ceil(max(p.side_length(st.a), p.side_length(st.b)) / spacing - 1e-9)
        # pair j sits at the same fraction of arc length along both edges (b reversed)
        f = np.arange(len(pairs)) / n
        np.testing.assert_allclose(a, ea.at_lengths(f), atol=1e-9)
        np.testing.assert_allclose(b, eb.at_lengths(1 - f if st.reverse else f), atol=1e-9)
        # the seam lengths the pairs stand for (trapezoid weights) add up to the stitch's mean length
        mean = 0.5 * (p.side_length(st.a) + p.side_length(st.b))
        assert m.seam_length[m.stitch == k].sum() == pytest.approx(mean * (1 - 0.5 * tip / n), rel=1e-12)


def test_partial_stitch_and_outline_kept():
    a = rectangle_panel(0.2, 0.1)
    b = rectangle_panel(0.1, 0.1, translation=(0.0, 0.0, 0.05))
    p = G.Pattern({"a": a, "b": b}, (G.Stitch(G.SeamSide("a", 0, 0.25, 0.75), G.SeamSide("b", 2)),))
    m = G.mesh_pattern(p, 0.02)
    pairs = m.seams
    assert len(pairs) == 6  # 10 cm at 2 cm: 5 segments, 6 matched points
    np.testing.assert_allclose(m.cloth.uv[pairs[:, 0], 0], np.linspace(0.05, 0.15, 6), atol=1e-12)
    np.testing.assert_allclose(m.cloth.uv[pairs[:, 1], 0], np.linspace(0.0, 0.1, 6), atol=1e-12)
    # symmetric: every stretch has an even number of segments (an axis across it meets a point)
    assert len(G.mesh_pattern(p, 0.02, symmetric=True).seams) == 7  # b's edge 2 runs −u
    np.testing.assert_allclose(m.positions[m.panel == 1][:, 2], 0.05)


# ------------------------------------------------------------------------------ sewing
def test_two_panels_sew_into_a_tube(cotton):
    """Two flat 20 × 10 cm panels, 6 cm apart, sewn along both short sides: the seams close
    (the gap within the penalty's f/k) and the cloth becomes a tube of the panels' girth
    (without a body or gravity, a flat one: its section's hull is still 2 × 20 cm round)."""
    w, h, gap = 0.2, 0.1, 0.06
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # stand the panels up (u → x, v → z)
    front = rectangle_panel(w, h, rotation=turn, translation=(0.0, -gap / 2, 0.0))
    back = rectangle_panel(w, h, rotation=turn, translation=(0.0, gap / 2, 0.0))
    # front edge 1 (u = w, going up) to back edge 1, front edge 3 (u = 0, going down) to back edge 3
    seams = (G.Stitch(G.SeamSide("front", 1), G.SeamSide("back", 1), reverse=False),
             G.Stitch(G.SeamSide("front", 3), G.SeamSide("back", 3), reverse=False))
    m = G.mesh_pattern(G.Pattern({"front": front, "back": back}, seams), 0.02)
    np.testing.assert_allclose(m.seam_gaps(m.positions), gap)
    scene = G.garment_scene(m, gravity=(0.0, 0.0, 0.0), seam_stiffness=1e5)
    drape = cj.settle(scene, cotton, max_steps=600)
    x = np.asarray(drape.positions)
    assert m.seam_gaps(x).max() < 5e-4
    # the girth of the mid-height section: twice the panel width (the membrane barely stretches)
    from scipy.spatial import ConvexHull

    section = x[np.abs(m.cloth.uv[:, 1] - h / 2) < 0.01][:, :2]
    assert ConvexHull(section).area == pytest.approx(2 * w, rel=0.05)  # a 2D hull's "area" is its perimeter


def test_a_seam_bends_like_the_cloth_it_joins(cotton):
    """A 4 cm cantilever (Γ ≈ 8 in cotton's warp) cut across its middle and sewn together
    again: with the seam's bending (the default) it droops as the uncut strip does and is
    smooth across the seam; with free seams (`seam_bending=False`) the outer half hangs
    from the seam as from a hinge, kinked by over 50°."""
    length = 0.04
    # Each strip's clamped panel reaches as far behind the clamp line x = 0 as it reaches
    # beyond and is meshed symmetrically: the clamp line, its axis, is then a row of particles
    # (on Triangle's own mesh it ran between particles: ragged, and the uncut strip drooped
    # 5 % past the heavy elastica, the sewn one 4 %).
    uncut = G.Pattern({"a": rectangle_panel(2 * length, 0.02, translation=(-length, 0.0, 0.0))})
    cut = G.Pattern({"a": rectangle_panel(length, 0.02, translation=(-length / 2, 0.0, 0.0)),
                     "b": rectangle_panel(length / 2, 0.02, translation=(length / 2, 0.0, 0.0))},
                    (G.Stitch(G.SeamSide("a", 1), G.SeamSide("b", 3)),))

    def droop(pattern, seam_bending):
        m = G.mesh_pattern(pattern, 0.004, seam_bending=seam_bending, symmetric=True)
        assert np.sum(np.abs(m.positions[:, 0]) <= 1e-9) >= 6  # the clamp line, 2 cm at 4 mm
        scene = G.garment_scene(m, held=m.positions[:, 0] <= 1e-9, seam_stiffness=1e5)
        return m, np.asarray(cj.settle(scene, cotton, max_steps=600).positions)

    _, x_uncut = droop(uncut, True)
    m, x_sewn = droop(cut, True)
    _, x_free = droop(cut, False)
    hinges = m.creases
    # a hinge per seam segment, resting flat, flat in the flat placement
    assert len(hinges.rest_angle) == len(m.seams) - 1 and np.all(np.asarray(hinges.rest_angle) == 0.0)
    np.testing.assert_allclose(np.asarray(hinges.angles(m.positions)), 0.0, atol=1e-12)
    assert G.mesh_pattern(cut, 0.004, seam_bending=False).creases is None
    tip = lambda x: -x[:, 2].min()
    assert tip(x_sewn) == pytest.approx(tip(x_uncut), rel=0.05)
    assert np.max(np.abs(np.degrees(np.asarray(hinges.angles(x_sewn))))) < 5.0
    assert np.min(np.abs(np.degrees(np.asarray(hinges.angles(x_free))))) > 50.0


def test_a_sewn_tube_pressed_flat_keeps_its_layers_apart(cotton):
    """The tube above with its back panel held and gravity pulling the front onto it: with
    self-collision the front comes to rest one thickness from the back and no mesh edge
    pierces a layer; without, the front sags through the back."""
    w, h, gap, thickness = 0.2, 0.1, 0.06, 2e-3
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    front = rectangle_panel(w, h, rotation=turn, translation=(0.0, -gap / 2, 0.0))
    back = rectangle_panel(w, h, rotation=turn, translation=(0.0, gap / 2, 0.0))
    seams = (G.Stitch(G.SeamSide("front", 1), G.SeamSide("back", 1), reverse=False),
             G.Stitch(G.SeamSide("front", 3), G.SeamSide("back", 3), reverse=False))
    m = G.mesh_pattern(G.Pattern({"front": front, "back": back}, seams), 0.02)
    held, towards_back = m.panel == 1, (0.0, 9.80665, 0.0)
    middle = (m.panel == 0) & (np.abs(m.cloth.uv[:, 0] - w / 2) < 0.04)
    layers = {}
    for self_collision in (thickness, None):
        scene = G.garment_scene(m, gravity=towards_back, held=held, seam_stiffness=1e5, self_collision=self_collision)
        layers[self_collision] = np.asarray(cj.settle(scene, cotton, max_steps=1500).positions)
    x = layers[thickness]
    assert m.seam_gaps(x).max() < 1e-3
    assert np.all(x[middle, 1] < gap / 2) and np.all(x[middle, 1] > gap / 2 - 1.2 * thickness)
    sewn = np.isin(np.arange(m.n_particles), m.seams)
    assert np.all(x[(m.panel == 0) & ~sewn, 1] < gap / 2)  # all of the front on its side of the back
    assert len(cj.crossings(x, m.cloth.faces, m.seams)) == 0
    assert np.any(layers[None][middle, 1] > gap / 2 + thickness)  # without: through the back panel


def test_a_dart_closes_and_shapes_the_panel(cotton):
    """A 20 × 15 cm panel with a 4 cm-wide, 8 cm-deep dart cut into its top edge: sewing the
    legs closes the wedge, and the panel bulges out of its plane (a cone at the tip). Flat is
    an equilibrium too (the dart's pull lies in the plane): a 1 mm bump starts the bulge."""
    corners = [(0, 0), (0.2, 0), (0.2, 0.15), (0.12, 0.15), (0.1, 0.07), (0.08, 0.15), (0, 0.15)]
    edges = tuple(G.Line(corners[k], corners[(k + 1) % len(corners)]) for k in range(len(corners)))
    p = G.Pattern({"skirt": G.Panel(edges)}, (G.dart("skirt", 3, 4),))
    assert len(p.darts) == 1
    m = G.mesh_pattern(p, 0.01)
    assert m.seam_gaps(m.positions).max() == pytest.approx(0.04)
    bump = m.positions.copy()
    bump[:, 2] = 1e-3 * np.exp(-np.sum((m.cloth.uv - [0.1, 0.1]) ** 2, axis=1) / 0.05**2)
    drape = cj.settle(G.garment_scene(m, gravity=(0.0, 0.0, 0.0), seam_stiffness=1e5), cotton, bump, max_steps=600)
    x = np.asarray(drape.positions)
    assert m.seam_gaps(x).max() < 1e-3
    assert np.ptp(x[:, 2]) > 1e-2  # no longer flat


# ------------------------------------------------------------------------------ body
def test_body_files_are_turned_z_up_in_metres_and_checked(tmp_path):
    import trimesh

    # a 1.7 m "body" standing along y, in cm, as GarmentCode's bodies and most scans are
    standing = trimesh.creation.capsule(height=140.0, radius=15.0)
    standing.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z → y
    path = tmp_path / "body.obj"
    standing.export(path)
    body = G.load_body(path, units="cm", up="y")
    assert np.ptp(body.vertices, axis=0) == pytest.approx([0.3, 0.3, 1.7], rel=1e-3)
    with pytest.raises(ValueError, match="170 m tall: check its units"):
        G.load_body(path, units="m", up="y")
    with pytest.raises(ValueError, match="no such body file"):
        G.load_body(tmp_path / "nobody.obj")
    (tmp_path / "junk.obj").write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match="junk.obj"):
        G.load_body(tmp_path / "junk.obj")
    torn = body.copy()
    torn.update_faces(np.arange(len(torn.faces)) > 0)
    with pytest.raises(ValueError, match="not closed"):
        G.load_body(torn, up="z")


# ------------------------------------------------------------------------------ mannequin
def test_mannequin_has_its_measurements_and_a_clean_inside():
    body = G.Mannequin.make(height=1.72, bust=0.92, waist=0.76, hips=0.99)
    h = 1.72
    assert body.girth(0.632 * h) == pytest.approx(0.76, rel=0.005)   # waist line
    assert body.girth(0.72 * h) == pytest.approx(0.92, rel=0.005)    # bust line
    assert body.girth(0.52 * h) == pytest.approx(0.99, rel=0.01)     # hip line (the legs blend in)
    inside = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.55], [0.09, 0.0, 0.4], [-0.09, 0.0, 0.1],
                       [0.35, 0.0, 1.2], [0.0, 0.0, 1.65]])  # torso, neck, legs, an arm, the head
    outside = np.array([[0.0, -0.3, 1.0], [0.0, 0.0, 1.9], [0.0, 0.0, 0.3], [0.0, 0.0, 0.7],
                        [0.5, 0.3, 1.0]])  # …, between the legs (twice)
    distance = jax.jit(lambda x: body.signed_distance(x))  # (compiled, as inside a solve)
    assert np.all(np.asarray(distance(jnp.asarray(inside))) < 0)
    assert np.all(np.asarray(distance(jnp.asarray(outside))) > 0)
    x = jnp.asarray(np.random.default_rng(0).uniform([-0.6, -0.4, 0.0], [0.6, 0.4, 1.9], (2000, 3)))
    normal = jax.jit(jax.vmap(jax.grad(lambda y: body.signed_distance(y[None])[0])))(x)
    assert bool(jnp.all(jnp.isfinite(normal)))
    with pytest.raises(ValueError, match="girths are in metres"):
        G.Mannequin.make(waist=76.0)
    with pytest.raises(ValueError, match="thigh girth"):
        G.Mannequin.make(thigh=0.2)
    with pytest.raises(ValueError, match="height must be"):
        G.Mannequin.make(height=172.0)


def test_the_mannequin_sampled_on_a_grid_is_close_to_its_formula():
    """`Mannequin.to_grid`: near the skin (−5 mm … +2 cm along the normals) within 0.3 mm of
    the analytic distance for 99 % of points, its normals within 5°, and the sign right
    wherever the formula is more than 2 mm from 0."""
    body = G.Mannequin.make()
    collider, skin = body.to_grid(0.01), body.to_trimesh(0.015)
    assert isinstance(collider, cj.GridSDF)
    rng = np.random.default_rng(1)
    v, n = np.asarray(skin.vertices), np.asarray(skin.vertex_normals)
    x = jnp.asarray(v + n * rng.uniform(-0.005, 0.02, (len(v), 1)))
    exact, grid = (jax.jit(lambda p, b=b: b.signed_distance(p))(x) for b in (body, collider))
    error = np.abs(np.asarray(grid - exact))
    assert np.percentile(error, 99) < 3e-4, np.percentile(error, 99)
    assert np.all(np.sign(np.asarray(grid))[np.abs(np.asarray(exact)) > 2e-3]
                  == np.sign(np.asarray(exact))[np.abs(np.asarray(exact)) > 2e-3])
    normals = [jax.jit(jax.vmap(jax.grad(lambda y, b=b: b.signed_distance(y[None])[0])))(x) for b in (body, collider)]
    cos = np.sum(np.asarray(normals[0] * normals[1]), 1) / np.prod([np.linalg.norm(np.asarray(m), axis=1) for m in normals], 0)
    assert np.percentile(np.degrees(np.arccos(np.clip(cos, -1, 1))), 99) < 5.0
    with pytest.raises(ValueError, match="sampling spacing"):
        body.to_grid(0.0)


def test_mannequins_shoulders_lie_below_garmentcodes_shoulder_seams():
    """GarmentCode places its mean body's shoulder seams at 1.39–1.42 m, 9–17 cm out from
    the midline (its jumpsuit's and shirt's). The mannequin's shoulder, seen from the front,
    must lie below 1.40 m there, or the seams, pulled together over it, slide off under the
    arms (they did with the arms' roots 2 cm higher: a bump of 1.412 m at 14 cm)."""
    body = G.Mannequin.make()
    z = np.linspace(1.2, 1.7, 1001)
    for x in np.arange(0.09, 0.171, 0.02):
        top = z[np.asarray(body.signed_distance(jnp.asarray(np.stack([0 * z + x, 0 * z, z], 1)))) < 0].max()
        assert 1.36 < top < 1.40, (x, top)


@pytest.mark.parametrize("thigh", [None, 0.5, 0.62])
def test_mannequins_thighs_have_their_girth_and_meet_only_at_the_crotch(thigh):
    """A trouser leg must pass between the thighs: the midline is outside the body from just
    below the crotch (0.47 of the height) to the floor; each thigh's section 2 cm below the
    crotch has the thigh girth (default 0.57 of the hips)."""
    h, hips = 1.72, 0.99
    body = G.Mannequin.make(height=h, hips=hips, thigh=thigh)
    distance = jax.jit(lambda x: body.signed_distance(x))
    z = np.linspace(0.05, 0.47 * h - 0.03, 60)
    midline = np.stack([0 * z, 0 * z, z], 1)
    assert np.all(np.asarray(distance(jnp.asarray(midline))) > 0)
    r = (0.57 * hips if thigh is None else thigh) / (2 * np.pi)
    z_top = 0.47 * h - 0.02
    # the thigh's axis: where its section is widest, seen from the front
    xs = np.linspace(0.0, 0.25, 501)
    row = np.stack([xs, 0 * xs - 0.5 * r, 0 * xs + z_top], 1)
    depth = np.asarray(distance(jnp.asarray(row)))
    axis_x = xs[np.argmin(depth)]
    angles = np.radians([0.0, 60.0, 90.0, 120.0, 240.0, 270.0, 300.0])  # away from the other thigh
    ring = np.stack([np.cos(angles), np.sin(angles), 0 * angles], 1)
    centre = np.array([axis_x, 0.0, z_top])
    assert np.all(np.asarray(distance(jnp.asarray(centre + 0.98 * r * ring))) < 0)
    assert np.all(np.asarray(distance(jnp.asarray(centre + 1.02 * r * ring))) > 0)


@pytest.mark.slow
def test_garmentcode_flare_skirt_sews_onto_the_mannequin(cotton):
    """GarmentCode's flare skirt, placed around the mannequin as its file says, sewn and
    draped under gravity in one solve (3 cm; ~90 s on 2 cores): the seams close, the skirt
    hangs from the hips and no particle is inside the body."""
    body = G.Mannequin.make()
    m = G.mesh_pattern(G.read_garmentcode(DATA / "flare_skirt_specification.json"), 0.03)
    drape = cj.settle(G.garment_scene(m, colliders=(body,)), cotton, max_steps=1500)
    x = np.asarray(drape.positions)
    assert m.seam_gaps(x).max() < 3e-3  # the goal
    assert float(jnp.min(body.signed_distance(jnp.asarray(x)))) > -2e-3
    assert 0.5 < x[:, 2].min() and x[:, 2].max() < 1.1  # between the knees and the waist
