"""Pleats: pressed folds in a pattern, their meshing (pieces joined along the folds, placed
folded), the crease hinges that hold them, and their GarmentCode extension."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import garment as G

W, H, DEPTH = 0.40, 0.30, 0.03
HANGING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # (u, v) → (x, z): a curtain


def rectangle(width=W, height=H, **placement):
    corners = [(0, 0), (width, 0), (width, height), (0, height)]
    return G.Panel(tuple(G.Line(corners[k], corners[(k + 1) % 4]) for k in range(4)), **placement)


def pleated(stitched=True):
    panel = rectangle(rotation=HANGING, translation=(0, 0, 0.5))
    for u in (0.10, 0.22):
        panel = G.knife_pleat(panel, (u, 0.1), DEPTH, stitched=stitched)
    return panel


def hinge(phi):
    """Two unit triangles on the edge (0,0,0)→(0,1,0): the left one flat, the right one
    turned up towards the front (+z) by phi."""
    return jnp.array([[0, 0, 0], [0, 1, 0], [-1, 0.5, 0], [0, 0, 0], [0, 1, 0], [np.cos(phi), 0.5, np.sin(phi)]],
                     dtype=float)


# ------------------------------------------------------------------------------ the crease energy
def test_fold_angle_is_signed_by_the_front_and_invariant_under_rigid_motions():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    for phi in (0.0, 0.7, 2.5, math.pi - 1e-3):
        x = hinge(phi)
        assert float(cj.fold_angles(x)) == pytest.approx(phi, abs=1e-12)  # valley: positive
        assert float(cj.fold_angles(x * jnp.array([1, 1, -1]))) == pytest.approx(-phi, abs=1e-12)  # mountain
        moved = x @ q.T + jnp.array([0.3, -2.0, 1.0])
        assert float(cj.fold_angles(moved)) == pytest.approx(phi, abs=1e-12)


def test_crease_energy_is_the_bending_across_its_line_over_its_width():
    fabric = cj.named_fabrics()["cotton"].replace(bend=jnp.array([2e-5, 5e-6]))
    # a crease along the warp bends the weft threads, one along the weft the warp threads
    for direction, rigidity in ((0.0, 5e-6), (math.pi / 2, 2e-5)):
        creases = cj.Creases.build([[0, 1, 2, 3, 4, 5]], math.pi / 2, 0.01, direction, 0.0, width=2e-3)
        for delta in (1e-3, 1e-2):
            x = hinge(math.pi / 2 + delta)
            e = float(creases.energy(x, fabric))
            assert e == pytest.approx(0.5 * rigidity / 2e-3 * 0.01 * delta**2, rel=1e-4)
        assert float(creases.energy(hinge(math.pi / 2), fabric)) == pytest.approx(0.0, abs=1e-18)
        # smooth through ±π, where pressed folds rest
        pressed = cj.Creases.build([[0, 1, 2, 3, 4, 5]], math.pi, 0.01, direction, 0.0)
        a, b = (float(pressed.energy(hinge(math.pi + s * 1e-3), fabric)) for s in (1, -1))
        assert a == pytest.approx(b, rel=1e-9) and a > 0
    with pytest.raises(ValueError, match="rest angle"):
        cj.Creases.build([[0, 1, 2, 3, 4, 5]], 4.0, 0.01, 0.0, 0.0)


# ------------------------------------------------------------------------------ meshing
def test_a_knife_pleated_panel_is_cut_along_its_folds_and_placed_folded():
    panel = pleated()
    assert len(panel.folds) == 4 and len(panel.tacks) == 4
    assert [round(math.degrees(f.angle)) for f in panel.folds] == [-180, 180, -180, 180]
    np.testing.assert_allclose(panel.folds[1].start, (0.13, 0.0), atol=1e-12)
    mesh = G.mesh_pattern(G.Pattern({"p": panel}), 0.02)
    uv, faces, x = np.asarray(mesh.cloth.uv), np.asarray(mesh.cloth.faces), mesh.positions
    # the pieces are placed by rigid motions: every triangle keeps its rest shape
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = lambda p: np.linalg.norm(p[e[:, 1]] - p[e[:, 0]], axis=1)
    np.testing.assert_allclose(length(x), length(uv), atol=1e-12)
    folds = mesh.stitch == -1
    pairs = mesh.seams[folds]
    assert len(pairs) == 4 * (math.ceil(H / 0.02) + 1) + 4  # every fold point, and two tacks a pleat
    along = pairs[:-4]
    np.testing.assert_allclose(uv[along[:, 0]], uv[along[:, 1]], atol=1e-12)  # the same material point
    np.testing.assert_allclose(x[along[:, 0]], x[along[:, 1]], atol=1e-12)  # joined where they start
    # one hinge per fold segment, placed 15° short of the pressed angles
    angles = np.degrees(np.asarray(mesh.creases.angles(jnp.asarray(x))))
    assert len(angles) == 4 * math.ceil(H / 0.02)
    np.testing.assert_allclose(np.abs(angles), 165.0, atol=1e-9)
    assert np.sum(angles < 0) == np.sum(angles > 0)  # a mountain and a valley fold per pleat


def test_a_fold_ending_on_a_stitched_edge_keeps_the_stitch_matched():
    skirt = rectangle(0.4, 0.3)
    skirt = G.knife_pleat(skirt, (0.137, 0.1), 0.021, stitched=False)  # ends inside the stitched waist
    band = rectangle(0.4 - 2 * 0.021, 0.04, translation=(0, 0.3, 0))
    pattern = G.Pattern({"skirt": skirt, "band": band}, [G.Stitch(G.SeamSide("skirt", 2), G.SeamSide("band", 0))])
    mesh = G.mesh_pattern(pattern, 0.02, length_tolerance=0.3)
    uv = np.asarray(mesh.cloth.uv)
    waist = mesh.seams[mesh.stitch == 0]
    # equal fractions of the stitch on both sides: the skirt's waist runs from u = 0.4 to 0,
    # and its start meets the band's end (u = 0.358)
    np.testing.assert_allclose(uv[waist[:, 0], 0] / 0.4, uv[waist[:, 1], 0] / (0.4 - 0.042), atol=1e-12)
    for fold in skirt.folds:  # each fold's end is a particle of the waist seam
        assert np.min(np.linalg.norm(uv[waist[:, 0]] - fold.end, axis=1)) < 1e-12


# ------------------------------------------------------------------------------ the drape
def test_pressed_pleats_hold_their_folds_and_free_hinges_fall_open():
    """A pleated curtain hung by its two top corners, its pleats not tacked: the creases
    close the folds from the placement's 165° to their pressed 180° and keep the pleats'
    width; the same cut cloth without creases (free hinges) lets its pleats fall open."""
    mesh = G.mesh_pattern(G.Pattern({"p": pleated(stitched=False)}), 0.02)
    uv = np.asarray(mesh.cloth.uv)
    held = (uv[:, 1] > H - 1e-9) & ((uv[:, 0] < 0.05) | (uv[:, 0] > W - 0.05))
    cotton = cj.named_fabrics()["cotton"]
    hem = uv[:, 1] < 1e-9
    results = {}
    for name, m in (("pressed", mesh), ("free", G.GarmentMesh(**{**mesh.__dict__, "creases": None}))):
        eq = cj.settle(G.garment_scene(m, held=held), cotton, max_steps=1000)
        x = np.asarray(eq.positions)
        results[name] = (np.abs(np.degrees(np.asarray(mesh.creases.angles(jnp.asarray(x))))), np.ptp(x[hem, 0]),
                         mesh.seam_gaps(x).max())
    angles, width, gap = results["pressed"]
    assert angles.min() > 165.0 and np.median(angles) > 175.0  # measured 169°, 177°
    assert width == pytest.approx(W - 4 * DEPTH, abs=0.005)  # measured 0.2796 m
    assert gap < 1e-3  # the folds' joins hold
    angles, width, _ = results["free"]
    assert np.median(angles) < 90.0 and width > W - 4 * DEPTH + 0.05  # measured 20°, 0.369 m


# ------------------------------------------------------------------------------ bad patterns
@pytest.mark.parametrize("fold, message", [
    (G.Fold((0.1, 0.05), (0.1, 0.15)), "off the outline"),
    (G.Fold((0.0, 0.0), (0.0, 0.3)), "leaves the panel"),  # along the outline
    (G.Fold((0.1, 0.2), (0.3, 0.2)), "leaves the panel"),  # across the notch
])
def test_a_fold_must_run_across_the_panel(fold, message):
    notched = [(0, 0), (0.4, 0), (0.4, 0.3), (0.2, 0.1), (0, 0.3)]  # a V cut into the top
    edges = tuple(G.Line(notched[k], notched[(k + 1) % 5]) for k in range(5))
    panel = G.Panel(edges, folds=(fold,))
    with pytest.raises(G.PatternError, match=message):
        G.Pattern({"skirt": panel}).validate()


def test_bad_folds_and_pleats_are_named():
    crossing = G.Panel(rectangle().edges, folds=(G.Fold((0.1, 0.0), (0.3, 0.3)), G.Fold((0.3, 0.0), (0.1, 0.3))))
    with pytest.raises(G.PatternError, match="panel 'skirt': folds 0 and 1 cross"):
        G.Pattern({"skirt": crossing}).validate()
    with pytest.raises(G.PatternError, match="angle"):
        G.Fold((0, 0), (0, 1), angle=0.0)
    with pytest.raises(G.PatternError, match="depth"):
        G.knife_pleat(rectangle(), (0.1, 0.1), -0.01)
    with pytest.raises(G.PatternError, match="does not cross"):
        G.knife_pleat(rectangle(), (0.39, 0.1), 0.03)  # its inner folds would lie outside
    tacked = G.Panel(rectangle().edges, tacks=(((0.1, 0.3), (0.2, 0.2)),))
    with pytest.raises(G.PatternError, match="tack 0"):
        G.Pattern({"skirt": tacked}).validate()


def test_folds_and_tacks_survive_a_garmentcode_file(tmp_path):
    pattern = G.Pattern({"p": pleated()}, name="curtain")
    back = G.read_garmentcode(G.write_garmentcode(pattern, tmp_path / "curtain_specification.json"))
    for a, b in zip(pattern.panels["p"].folds, back.panels["p"].folds, strict=True):
        np.testing.assert_allclose([a.start, a.end], [b.start, b.end], atol=1e-12)
        assert (a.angle, a.width) == pytest.approx((b.angle, b.width), abs=1e-12)
    for a, b in zip(pattern.panels["p"].tacks, back.panels["p"].tacks, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    m1, m2 = (G.mesh_pattern(p, 0.03) for p in (pattern, back))
    np.testing.assert_allclose(m1.positions, m2.positions, atol=1e-12)
    spec = G.to_spec(pattern)
    spec["pattern"]["panels"]["p"]["clothjax"]["folds"][1]["angle_deg"] = "flat"
    with pytest.raises(G.PatternError, match="panel 'p': fold 1 angle"):
        G.from_spec(spec)


def test_the_shipped_pleated_skirt_folds_into_the_a_line_skirt():
    pleated, plain = G.shipped("pleated_skirt"), G.shipped("skirt")
    for name in ("front", "back"):
        panel = pleated.panels[name]
        assert len(panel.folds) == 4 and len(panel.tacks) == 4
        hem = lambda p: next(e for e in p.edges if e.label == "hem").length
        # each pleat lets in and folds away 2 × 3 cm
        assert hem(panel) - hem(plain.panels[name]) == pytest.approx(4 * 0.03, abs=1e-9)
    mesh = G.mesh_pattern(pleated, 0.03)
    # the pleats' hinges (the seams' rest flat)
    assert mesh.creases is not None and np.count_nonzero(np.asarray(mesh.creases.rest_angle)) == 8 * math.ceil(0.55 / 0.03)


def test_the_gradient_through_a_pleated_drape_sees_the_creases():
    """d(hem width)/d(bend) of the pleated curtain by the implicit function theorem equals
    central differences from the base drape (`x0=`): the creases' stiffness follows the
    fitted bending."""
    import jax

    mesh = G.mesh_pattern(G.Pattern({"p": pleated(stitched=False)}), 0.03)
    uv = np.asarray(mesh.cloth.uv)
    held = (uv[:, 1] > H - 1e-9) & ((uv[:, 0] < 0.05) | (uv[:, 0] > W - 0.05))
    hem = jnp.asarray(np.nonzero(uv[:, 1] < 1e-9)[0])
    scene = G.garment_scene(mesh, held=held)
    fabric = cj.named_fabrics()["cotton"].replace(bend=jnp.array([4e-6, 2e-6]))  # light: the pleats give a little
    x0 = cj.settle(scene, fabric, max_steps=1000).positions

    def width(bend, steps):
        x = cj.settle(scene, fabric.replace(bend=bend), x0, max_steps=steps).positions[hem, 0]
        return jnp.max(x) - jnp.min(x)

    bend = fabric.bend
    grad = jax.grad(lambda b: width(b, 0))(bend)
    for k in range(2):
        step = jnp.zeros(2).at[k].set(0.01 * bend[k])
        fd = (width(bend + step, 1000) - width(bend - step, 1000)) / (2 * step[k])
        assert float(grad[k]) == pytest.approx(float(fd), rel=0.02, abs=1e-3 * float(jnp.abs(grad).max()))
    assert float(grad[0]) < 0  # stiffer creases (the warp across vertical folds) hold the pleats closer


def test_a_coarse_drape_carries_onto_a_finer_mesh_layer_by_layer():
    """`meshing.transfer` places each fine particle at its material point in the coarse
    mesh's piece of cloth it was meshed in: the folded placement (each layer a rigid
    motion of the flat panel) carries over exactly, though the layers share the fold
    lines' material coordinates. A transfer to the same mesh changes nothing."""
    pattern = G.Pattern({"p": pleated(), "q": rectangle(rotation=HANGING, translation=(0, 0.3, 0.5))})
    coarse, fine = G.mesh_pattern(pattern, 0.04), G.mesh_pattern(pattern, 0.015)
    pc, pf = G.pieces(coarse), G.pieces(fine)
    assert len(np.unique(pf)) == 6  # five layers of the pleated panel, one plain panel
    np.testing.assert_allclose(G.transfer(coarse, coarse.positions, fine), fine.positions, atol=1e-12)
    # each layer moved by its own rigid shift: the points of a fold line follow their own layer
    centre = lambda m, p: {q: (m.panel[p == q][0], m.cloth.uv[p == q].mean(0)) for q in np.unique(p)}  # noqa: E731
    cc, cf = centre(coarse, pc), centre(fine, pf)
    match = {q: min((r for r in cc if cc[r][0] == panel), key=lambda r: np.linalg.norm(cc[r][1] - c))
             for q, (panel, c) in cf.items()}
    shift = np.random.default_rng(1).normal(scale=0.05, size=(pc.max() + 1, 3))
    np.testing.assert_allclose(G.transfer(coarse, coarse.positions + shift[pc], fine),
                               fine.positions + shift[[match[q] for q in pf]], atol=1e-12)
    x = np.random.default_rng(0).normal(size=coarse.positions.shape)
    np.testing.assert_allclose(G.transfer(coarse, x, coarse), x, atol=1e-12)
