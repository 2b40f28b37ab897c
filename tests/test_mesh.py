import numpy as np
import pytest
import trimesh

import clothjax as cj
from clothjax import mesh
from clothjax.garment.pattern import polygon_area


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


def test_triangulate_a_pattern_with_a_hole_and_a_segment():
    outline = [[0.0, 0.0], [0.2, 0.0], [0.2, 0.1], [0.0, 0.1]]
    hole = [[0.05, 0.03], [0.08, 0.03], [0.08, 0.06], [0.05, 0.06]]
    c = mesh.triangulate(outline, 0.01, holes=[hole], segments=[[[0.12, 0.0], [0.12, 0.1]]], grain=0.2)
    np.testing.assert_allclose(c.face_areas().sum(), 0.02 - 0.03 * 0.03, rtol=1e-12)
    np.testing.assert_allclose(c.grain, 0.2)
    edges = c.edges()
    length = np.linalg.norm(c.uv[edges[:, 1]] - c.uv[edges[:, 0]], axis=1)
    assert length.max() < 1.6 * 0.01 and abs(np.median(length) / 0.01 - 1) < 0.2  # about the spacing
    # the segment is a line of the mesh: no triangle crosses u = 0.12
    u = c.uv[c.faces, 0]
    assert not np.any((u.min(1) < 0.12 - 1e-9) & (u.max(1) > 0.12 + 1e-9))
    assert len(c.boundary_loops()) == 2


def test_triangulate_given_points_keeps_them():
    box = [[0.0, 0.0], [0.1, 0.0], [0.1, 0.05], [0.0, 0.05]]
    pts = mesh.jittered_points((0, 0), (0.1, 0.05), 0.01, seed=4)
    c = mesh.triangulate(box, 0.01, points=pts)
    kept = cj.mesh.interpolation(c, pts)[1].max(1) > 1 - 1e-9  # each point is a vertex
    assert kept.mean() > 0.9
    np.testing.assert_allclose(c.face_areas().sum(), 0.005, rtol=1e-12)


def test_triangulate_can_keep_the_outline_as_given():
    """keep_outline: the outline's points are the first particles, in order, and the boundary
    has no others (a stitched edge keeps the points matched to its partner's)."""
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = np.stack([0.1 * np.cos(t) * (1 + 0.2 * np.cos(3 * t)), 0.07 * np.sin(t)], 1)
    c = mesh.triangulate(ring, 0.012, keep_outline=True)
    np.testing.assert_array_equal(c.uv[: len(ring)], ring)
    (loop,) = c.boundary_loops()
    assert sorted(loop.tolist()) == list(range(len(ring)))
    assert c.n_particles > len(ring)  # and an interior


@pytest.mark.parametrize("turn", [0.0, 0.6])
def test_triangulate_meshes_a_symmetric_outline_symmetrically(turn):
    """mirror: a mirror-symmetric outline (here about a line turned by `turn` rad) gets a mesh
    that is its own mirror image, particle for particle and face for face, with the outline
    kept as given."""
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = np.stack([0.1 * np.cos(t) * (1 + 0.2 * np.cos(3 * t)), 0.07 * np.sin(t)], 1)
    rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    ring = ring @ rot.T
    assert mesh.mirror_axis(ring) is not None
    c = mesh.triangulate(ring, 0.012, keep_outline=True, mirror=True)
    np.testing.assert_array_equal(c.uv[: len(ring)], ring)
    (loop,) = c.boundary_loops()
    assert sorted(loop.tolist()) == list(range(len(ring)))
    np.testing.assert_allclose(c.face_areas().sum(), polygon_area(ring), rtol=1e-12)
    # reflect every particle about the axis (the u axis, turned): each lands on a particle
    axis = rot[:, 0]
    reflected = 2 * (c.uv @ axis)[:, None] * axis - c.uv
    gap = np.linalg.norm(reflected[:, None] - c.uv[None], axis=2)
    image = gap.argmin(1)
    assert gap.min(1).max() < 1e-12
    assert sorted(image.tolist()) == list(range(c.n_particles))
    faces = {tuple(sorted(f)) for f in c.faces.tolist()}
    assert {tuple(sorted(f)) for f in image[c.faces].tolist()} == faces
    assert c.n_particles > len(ring) + 10  # and an interior


@pytest.mark.parametrize("mirror", [False, True])
def test_congruent_outlines_get_congruent_meshes(mirror):
    """congruent_mesh: an outline that is a moved (or mirrored) copy of a meshed one, its
    points renumbered from elsewhere, gets the moved mesh; a different outline gets None."""
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    ring = np.stack([0.1 * np.cos(t) + 0.02 * np.sin(2 * t), 0.06 * np.sin(t) + 0.01 * np.cos(3 * t)], 1)
    c = mesh.triangulate(ring, 0.015, keep_outline=True, grain=0.1)
    turn = np.array([[np.cos(1.1), -np.sin(1.1)], [np.sin(1.1), np.cos(1.1)]])
    if mirror:
        turn = turn @ np.diag([1.0, -1.0])
    moved = np.roll(ring @ turn.T + [0.3, -0.2], 7, axis=0)
    if mirror:
        moved = moved[::-1]  # a mirror image runs the other way round: still counter-clockwise
    copy = mesh.congruent_mesh(c, len(ring), moved, grain=0.4)
    np.testing.assert_array_equal(copy.uv[: len(ring)], moved)
    np.testing.assert_allclose(copy.uv[len(ring):], c.uv[len(ring):] @ turn.T + [0.3, -0.2], atol=1e-12)
    assert np.all(copy.grain == 0.4)
    np.testing.assert_allclose(np.sort(copy.face_areas()), np.sort(c.face_areas()), rtol=1e-9)
    bent = moved.copy()
    bent[3] += 1e-4
    assert mesh.congruent_mesh(c, len(ring), bent) is None
    assert mesh.congruent_mesh(c, len(ring), moved[:-1]) is None


def test_mirror_axis_finds_only_true_mirrors():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert mesh.mirror_axis(square) is not None  # a diagonal passes through two corners
    lopsided = np.array([[0, 0], [1, 0], [1.2, 1], [0, 1]], float)
    assert mesh.mirror_axis(lopsided) is None
    # symmetric, but its axes cross sides between points: no point of the outline is on them
    rect = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)
    assert mesh.mirror_axis(rect) is None
    # and the mesh then is Triangle's own
    c = mesh.triangulate(rect * 0.1, 0.02, keep_outline=True, mirror=True)
    np.testing.assert_allclose(c.face_areas().sum(), 0.02, rtol=1e-12)


@pytest.mark.parametrize("outline, spacing, message", [
    ([[0, 0], [1, 1], [1, 0], [0, 1]], 0.1, "intersects itself"),
    ([[0, 0], [1, 0]], 0.1, "at least 3"),
    ([[0, 0], [1, 0], [np.nan, 1]], 0.1, "NaN"),
    ([[0, 0], [1, 0], [0, 1]], -0.1, "positive"),
    ([[0, 0], [1, 0], [0, 1]], 5.0, "coarser"),
])
def test_triangulate_rejects_bad_outlines(outline, spacing, message):
    with pytest.raises(cj.MeshError, match=message):
        mesh.triangulate(outline, spacing)
