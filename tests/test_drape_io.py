import numpy as np
import pytest
import trimesh

import clothjax as cj
from clothjax import lab


@pytest.fixture(scope="module")
def strip(cotton):
    return lab.cantilever(cotton, length=0.06)


@pytest.mark.parametrize("ext", ["h5", "obj", "ply", "stl", "png"])
def test_every_format_is_written(strip, tmp_path, ext):
    path = strip.save(tmp_path / f"strip.{ext}")
    assert path.stat().st_size > 0
    if ext in ("obj", "ply", "stl"):
        m = trimesh.load(path, process=False)
        assert m.faces.shape[0] == strip.faces.shape[0]
    assert [p.name for p in tmp_path.iterdir()] == [f"strip.{ext}"]  # no temporary left


def test_h5_round_trip(strip, tmp_path):
    strip.save(tmp_path / "s.h5")
    back = cj.load(tmp_path / "s.h5")
    np.testing.assert_allclose(back.positions, strip.positions)
    np.testing.assert_array_equal(back.faces, strip.faces)
    np.testing.assert_allclose(back.fabric.bend, strip.fabric.bend)
    assert back.kind == "cantilever"
    np.testing.assert_allclose(back.measures()["chord_angle_deg"], strip.measures()["chord_angle_deg"])


def test_failed_write_leaves_nothing(strip, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(cj.Drape, "_write_h5", boom)
    with pytest.raises(RuntimeError):
        strip.save(tmp_path / "s.h5")
    assert list(tmp_path.iterdir()) == []


def test_bad_paths(strip, tmp_path):
    with pytest.raises(ValueError, match="format"):
        strip.save(tmp_path / "s.txt")
    with pytest.raises(FileNotFoundError):
        strip.save(tmp_path / "missing" / "s.h5")
    with pytest.raises(ValueError, match="not a clothjax drape"):
        (tmp_path / "junk.h5").write_text("not hdf5")
        cj.load(tmp_path / "junk.h5")


def test_trimesh_export(strip):
    m = strip.to_trimesh()
    assert m.vertices.shape == (strip.positions.shape[0], 3)


def test_a_garment_picture_leaves_out_only_the_skin_facing_away():
    """`render._facing`: a view of a closed skin draws the triangles that face it or lie
    within the perspective's margin of its silhouette, and leaves out the far side; a skin
    wound inward or inconsistently is drawn whole (nothing it shows could be lost)."""
    from clothjax.render import _facing

    sphere = trimesh.creation.icosphere(subdivisions=3)
    for azim, elev in ((-90, 8), (0, 8), (90, 8), (30, 60)):
        a, e = np.radians(azim), np.radians(elev)
        towards = sphere.face_normals @ [np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]
        kept = _facing(sphere, azim, elev)
        assert kept[towards >= 0].all() and not kept[towards < -0.2].any()
        assert 0.5 < kept.mean() < 0.6
    inward = trimesh.Trimesh(sphere.vertices, sphere.faces[:, ::-1], process=False)
    assert _facing(inward, -90, 8).all()
    scrambled = sphere.faces.copy()
    scrambled[::2] = scrambled[::2, ::-1]
    assert _facing(trimesh.Trimesh(sphere.vertices, scrambled, process=False), -90, 8).all()
