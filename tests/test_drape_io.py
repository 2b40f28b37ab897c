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
