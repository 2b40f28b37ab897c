"""Arranging panels around the body: cylinders, body parts, unplaced GarmentCode panels."""

import dataclasses
import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from clothjax import garment
from clothjax.garment import Arrangement, Cylinder, PatternError

SHIRT = Path(__file__).parent / "data" / "garmentcode" / "shirt_mean_specification.json"


@pytest.fixture(scope="module")
def body():
    return garment.Mannequin.make()


def _unplaced_shirt(tmp_path):
    """GarmentCode's mean shirt as a file without any placement."""
    spec = json.loads(SHIRT.read_text())
    for panel in spec["pattern"]["panels"].values():
        del panel["translation"], panel["rotation"]
    path = tmp_path / "unplaced_specification.json"
    path.write_text(json.dumps(spec))
    return garment.read_garmentcode(path)


def _edge_lengths(x, faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)


def test_rolling_onto_a_cylinder_keeps_lengths_and_lays_the_panel_at_the_radius():
    edges = [garment.Line((0, 0), (0.3, 0)), garment.Line((0.3, 0), (0.3, 0.2)),
             garment.Line((0.3, 0.2), (0, 0.2)), garment.Line((0, 0.2), (0, 0))]
    flat = garment.Panel(edges, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], (-0.15, -0.3, 1.0))  # upright, facing −y, 30 cm out
    rolled = dataclasses.replace(flat, wrap=Cylinder((0, 0, 0), (0, 0, 1), 0.08))
    pattern = lambda p: garment.Pattern({"p": p}, ())
    m0, m1 = garment.mesh_pattern(pattern(flat), 0.02), garment.mesh_pattern(pattern(rolled), 0.02)
    x = m1.positions
    np.testing.assert_allclose(np.hypot(x[:, 0], x[:, 1]), 0.08, atol=1e-12)  # on the cylinder
    np.testing.assert_allclose(x[:, 2], m0.positions[:, 2], atol=1e-12)  # heights along the axis kept
    # the 30 cm panel wraps 0.3 / 0.08 rad round the axis; chords of 2 cm edges shorten by < 0.6 %
    angle = np.arctan2(x[:, 0], -x[:, 1])  # from the front (−y) towards +x
    assert np.ptp(angle) == pytest.approx(0.3 / 0.08, rel=1e-9)
    ratio = _edge_lengths(x, m1.cloth.faces) / _edge_lengths(m0.positions, m0.cloth.faces)
    assert 0.994 < ratio.min() and ratio.max() <= 1 + 1e-12


def test_a_cylinder_along_the_panels_normal_and_bad_arrangements_are_named():
    edges = [garment.Line((0, 0), (0.1, 0)), garment.Line((0.1, 0), (0, 0.1)), garment.Line((0, 0.1), (0, 0))]
    panel = garment.Panel(edges, wrap=Cylinder((0, 0, 0), (0, 1, 0), 0.1))  # faces +z: an axis along y lies along it
    panel.place(np.zeros((1, 2)))
    with pytest.raises(PatternError, match="runs through the panel's plane"):
        garment.Panel(edges, wrap=Cylinder((0, 0, 0), (0, 0, 1), 0.1)).place(np.zeros((1, 2)))
    with pytest.raises(PatternError, match="panel 'p': the cylinder's axis runs through"):
        garment.Pattern({"p": garment.Panel(edges, wrap=Cylinder((0, 0, 0), (0, 0, 1), 0.1))}, ()).validate()
    with pytest.raises(PatternError, match="radius"):
        Cylinder((0, 0, 0), (0, 0, 1), -0.1)
    with pytest.raises(PatternError, match="unknown body part 'tail'"):
        Arrangement("tail")
    pattern = garment.Pattern({"p": panel}, ())
    with pytest.raises(PatternError, match="unknown panel 'q'"):
        garment.arrange(pattern, arrangement={"q": Arrangement()})
    unplaced = garment.Pattern({"sleeve": garment.Panel(edges)}, ())
    with pytest.raises(PatternError, match="which arm"):
        garment.arrange(unplaced)


def test_a_body_meshs_parts_are_found_where_the_mannequins_are(body):
    exact, found = garment.body_parts(body), garment.body_parts(body.to_trimesh(0.015))
    assert set(found) == set(garment.PARTS)
    for name in garment.PARTS:
        assert np.degrees(np.arccos(exact[name].axis @ found[name].axis)) < 10, name
        # the mesh's axis passes within 2 cm of the mannequin's, midway along its part
        mid = 0.5 * (exact[name].top + exact[name].bottom)
        assert float(found[name].distance(mid[None])[0]) < 0.02, name


def test_an_unplaced_garmentcode_shirt_is_arranged_round_torso_and_arms(tmp_path, body):
    pattern = _unplaced_shirt(tmp_path)
    assert not any(p.placed for p in pattern.panels.values())
    arranged = garment.arrange(pattern, body)
    parts = garment.body_parts(body)
    mesh = garment.mesh_pattern(arranged, 0.02)
    x = mesh.positions
    depth = np.asarray(body.signed_distance(jnp.asarray(x)))
    assert depth.min() > -0.005 and (depth < 0).mean() < 0.01  # (nearly) all outside the skin at the start
    for k, name in enumerate(mesh.panel_names):
        part = garment.infer_arrangement(name, pattern.panels[name], pattern=pattern).part
        assert part == ("torso" if "torso" in name else f"{name.split('_')[0]}_arm")
        centre = x[mesh.panel == k].mean(0)
        nearest = min(parts.values(), key=lambda p: float(p.distance(centre[None])[0]))
        assert nearest.name == part, name
    # rolled, not stretched: each triangle's edges as long as in the flat panel (to the chords' 1 %)
    uv_lengths = _edge_lengths(np.c_[mesh.cloth.uv, np.zeros(len(x))], mesh.cloth.faces)
    ratio = _edge_lengths(x, mesh.cloth.faces) / uv_lengths
    assert 0.99 < ratio.min() and ratio.max() < 1 + 1e-9
    # and it is written and read back as arranged: same cylinders, same start
    path = garment.write_garmentcode(arranged, tmp_path / "arranged.json")
    again = garment.read_garmentcode(path)
    assert all(p.placed and p.wrap is not None for p in again.panels.values())
    for name, panel in again.panels.items():
        assert panel.wrap.radius == pytest.approx(arranged.panels[name].wrap.radius, rel=1e-9)
        before = arranged.panels[name]
        np.testing.assert_allclose(panel.place(panel.outline()), before.place(before.outline()), atol=1e-9)
    # written unplaced, it stays unplaced
    spec = garment.to_spec(pattern)
    assert not any("translation" in p for p in spec["pattern"]["panels"].values())


def test_wrap_rolls_placed_panels_round_their_parts_where_they_are(body):
    pattern = garment.read_garmentcode(SHIRT)
    wrapped = garment.arrange(pattern, body, wrap=True)
    parts = garment.body_parts(body)
    for name, panel in wrapped.panels.items():
        assert panel.wrap is not None
        # the axis is the part's its name says (a bodice's, not an arm's, though both are near)
        expected = parts["torso" if "torso" in name else f"{name.split('_')[0]}_arm"]
        np.testing.assert_allclose(panel.wrap.axis, expected.axis, atol=1e-12)
        np.testing.assert_allclose(panel.rotation, pattern.panels[name].rotation, atol=1e-12)
    x = garment.mesh_pattern(wrapped, 0.03).positions
    assert float(np.asarray(body.signed_distance(jnp.asarray(x))).min()) > 0  # none inside


@pytest.mark.slow
def test_an_unplaced_garmentcode_shirt_sews_onto_the_mannequin(tmp_path, body):
    import clothjax as cj

    sewn = garment.sew(_unplaced_shirt(tmp_path), cj.named_fabrics()["cotton"], body=body, resolution=0.03)
    r = sewn.report()
    assert r["converged"] and r["largest_seam_gap_m"] <= 0.003 and r["inside_2mm_fraction"] < 0.001
