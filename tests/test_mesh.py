import numpy as np
import pytest
import trimesh

import clothjax as cj
from clothjax import mesh


def test_rectangle_areas_and_edges():
    c = mesh.rectangle(0.2, 0.1, 0.01)
    assert np.isclose(c.face_areas().sum(), 0.02)
    assert np.isclose(c.vertex_areas().sum(), 0.02)
    assert np.all(c.face_areas() > 0)  # counter-clockwise
    (loop,) = c.boundary_loops()
    assert len(loop) == 2 * (20 + 10)


def test_disc_resolves_rings_exactly():
    c = mesh.disc(0.15, 0.008, rings=(0.09,))
    r = np.linalg.norm(c.uv, axis=1)
    assert np.isclose(r.max(), 0.15)
    on_ring = np.isclose(r, 0.09, atol=1e-12)
    assert on_ring.sum() >= 2 * np.pi * 0.09 / 0.008 * 0.9
    # no triangle crosses the ring: it is a line of the mesh
    rf = r[c.faces]
    assert not np.any((rf.min(1) < 0.09 - 1e-9) & (rf.max(1) > 0.09 + 1e-9))
    assert np.isclose(c.face_areas().sum(), np.pi * 0.15**2, rtol=2e-3)


def test_from_trimesh_and_flatness():
    quad = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    assert mesh.from_trimesh(quad).faces.shape == (2, 3)
    bent = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 1], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(cj.MeshError, match="flat"):
        mesh.from_trimesh(bent)


@pytest.mark.parametrize("uv,faces,match", [
    (np.zeros((3, 3)), [[0, 1, 2]], "shape"),
    ([[0, 0], [1, 0], [np.nan, 1]], [[0, 1, 2]], "NaN"),
    ([[0, 0], [1, 0], [2, 0]], [[0, 1, 2]], "degenerate"),
    ([[0, 0], [1, 0], [0, 1]], [[0, 1, 3]], "outside"),
    ([[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1, 2]], "no triangle"),
    ([[0, 0], [1, 0], [0, 1], [0, -1], [1, 1]], [[0, 1, 2], [0, 1, 3], [0, 1, 4]], "non-manifold"),
])
def test_malformed_meshes_are_refused(uv, faces, match):
    with pytest.raises(cj.MeshError, match=match):
        cj.Cloth(np.asarray(uv, float), np.asarray(faces))


def test_bad_spacing():
    with pytest.raises(cj.MeshError, match="resolution"):
        mesh.rectangle(0.1, 0.1, -0.01)
    with pytest.raises(cj.MeshError, match="coarser"):
        mesh.disc(0.1, 0.5)
