"""Self-collision: the point–triangle distance, the candidate search, layers kept apart in
`settle` and `simulate`, the gradient through the contact, and the crossing check."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax.collision import _neighbourhood, _search

THICKNESS = 2e-3


def test_point_triangle_distance_is_the_distance_to_the_closest_point():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(200, 3, 3))
    p = rng.normal(size=(200, 3)) * 2
    # the triangle sampled densely in barycentric coordinates
    s = np.linspace(0, 1, 201)
    u, v = np.meshgrid(s, s)
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    samples = tri[:, None, 0] + u[None, :, None] * (tri[:, None, 1] - tri[:, None, 0]) \
        + v[None, :, None] * (tri[:, None, 2] - tri[:, None, 0])
    brute = np.linalg.norm(samples - p[:, None], axis=-1).min(1)
    d_np = cj.point_triangle_distance(p, tri[:, 0], tri[:, 1], tri[:, 2], xp=np)
    d_jax = np.asarray(cj.point_triangle_distance(jnp.asarray(p), *(jnp.asarray(tri[:, k]) for k in range(3))))
    np.testing.assert_allclose(d_np, d_jax, rtol=1e-12)
    assert np.all(d_np <= brute + 1e-12)  # never farther than a point of the triangle
    assert np.all(brute - d_np <= 0.02 * np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1).max())


def _crumpled(spacing=0.02):
    """A 20 cm square crumpled by a smooth random field: many near-contacts."""
    cloth = cj.mesh.rectangle(0.2, 0.2, spacing)
    u, v = cloth.uv[:, 0], cloth.uv[:, 1]
    x = np.stack([u * 0.3 + 0.02 * np.sin(40 * v), v * 0.3, 0.03 * np.sin(60 * u) * np.cos(30 * v)], 1)
    return cloth, x


def test_candidates_are_every_pair_within_the_radius_outside_the_neighbourhood():
    cloth, x = _crumpled()
    faces = np.asarray(cloth.faces)
    seams = np.array([[0, len(x) - 1]])  # a seam joining two corners
    hood = _neighbourhood(faces, len(x), seams, 1)
    assert _neighbourhood(faces, len(x), seams, 1) is hood  # one per mesh: scenes share programs
    radius = 0.012
    got = _search(hood, x, radius, capacity=100_000)
    got = {tuple(r[:2]) for r in got[got[:, 0] >= 0]}
    n, f = len(x), len(faces)
    p, t = np.meshgrid(np.arange(n), np.arange(f), indexing="ij")
    p, t = p.ravel(), t.ravel()
    d = cj.point_triangle_distance(x[p], x[faces[t, 0]], x[faces[t, 1]], x[faces[t, 2]], xp=np)
    excluded = np.isin(p * f + t, hood.excluded)
    want = {(a, b) for a, b in zip(p[(d < radius) & ~excluded], t[(d < radius) & ~excluded])}
    assert got == want and len(want) > 100
    # a particle's own triangles, its neighbours' and its seam partner's are never candidates
    assert not any(a in faces[b] for a, b in got)
    assert all(b not in np.nonzero((faces == n - 1).any(1))[0] for a, b in got if a == 0)
    # too many: the closest are kept
    few = _search(hood, x, radius, capacity=50)
    assert (few[:, 0] >= 0).all() and {tuple(r[:2]) for r in few} <= want


def test_the_cloth_near_a_particle_is_never_its_candidate_but_a_folded_layer_is():
    cloth = cj.mesh.rectangle(0.2, 0.1, 0.01)
    flat = np.concatenate([cloth.uv, np.zeros((cloth.n_particles, 1))], 1)
    build = lambda x, **kw: cj.SelfCollision.build(cloth.faces, x, thickness=0.002, margin=0.02, **kw)
    assert (np.asarray(build(flat, uv=cloth.uv).pairs)[:, 0] < 0).all()
    assert (np.asarray(build(flat).pairs)[:, 0] >= 0).sum() > 0  # one ring is not the 2.2 cm searched
    # folded in half at u = 0.1, the halves 5 mm apart: each half's particles see the other half
    u = cloth.uv[:, 0]
    folded = np.where((u > 0.1)[:, None], np.stack([0.2 - u, cloth.uv[:, 1], np.full_like(u, 0.005)], 1), flat)
    pairs = np.asarray(build(folded, uv=cloth.uv).pairs)
    pairs = pairs[pairs[:, 0] >= 0]
    faces = np.asarray(cloth.faces)
    lower = u[pairs[:, 0]] < 0.1
    upper_face = u[faces[pairs[:, 1]]].mean(1) > 0.1
    assert len(pairs) > 100 and np.all(lower == upper_face)  # only across the fold
    side = pairs[:, 2]  # the side of its triangle each particle is on: one for each half
    assert set(side[lower]) == {side[lower][0]} and set(side[~lower]) == {side[lower][0]}
    # the search inside a compiled program (the host function) finds the same pairs
    collision = build(flat, uv=cloth.uv)
    np.testing.assert_array_equal(jax.jit(lambda x: collision.candidates(x))(jnp.asarray(folded)),
                                  build(folded, uv=cloth.uv).pairs)


def test_the_two_sides_of_a_seam_folded_flat_see_each_other_next_to_the_seam():
    """Two panels sewn along an edge and folded onto each other at the seam, 5 mm apart (a
    sleeve's underseam): a particle one edge from the seam has the other side's triangles
    beside the seam as candidates. Only the seam's own ring is excluded across it; the
    rings the search radius spans stay within a panel (across a seam they let 68 of the 72
    crossings of GarmentCode's shirt, sewn at 2 cm, through)."""
    a = cj.mesh.rectangle(0.1, 0.1, 0.01)
    n = a.n_particles
    cloth = cj.Cloth(np.concatenate([a.uv, a.uv + [0.1, 0.0]]), np.concatenate([a.faces, a.faces + n]))
    u, v = a.uv[:, 0], a.uv[:, 1]
    seam = np.array([[i, n + j] for i in np.nonzero(np.isclose(u, 0.1))[0]
                     for j in np.nonzero(np.isclose(u, 0.0) & np.isclose(v, v[i]))[0]])
    x = np.concatenate([np.c_[u, v, np.zeros(n)], np.c_[0.1 - u, v, np.full(n, 0.005)]])  # B folded back over A
    pairs = np.asarray(cj.SelfCollision.build(cloth.faces, x, thickness=0.002, margin=0.02, joined=seam,
                                              uv=cloth.uv).pairs)
    pairs = pairs[pairs[:, 0] >= 0]
    faces = np.asarray(cloth.faces)
    next_to_seam = np.isclose(u[pairs[:, 0] % n], 0.09) & (pairs[:, 0] < n)
    other_side = (faces[pairs[:, 1]] >= n).all(1) & (u[faces[pairs[:, 1]] % n].mean(1) < 0.015)
    assert np.any(next_to_seam & other_side)
    # and no particle's own seam partner's triangles
    partner = dict(map(tuple, seam))
    assert not any(partner.get(p, -1) in faces[f] for p, f in pairs[:, :2])


def _two_sheets(spacing=0.02, drop=0.01):
    """A 10 cm square `drop` above a held 20 cm square, over a ground 5 cm below: one cloth."""
    a, b = cj.mesh.rectangle(0.2, 0.2, spacing), cj.mesh.rectangle(0.1, 0.1, spacing)
    cloth = cj.Cloth(np.concatenate([a.uv, b.uv + 1.0]), np.concatenate([a.faces, b.faces + a.n_particles]))
    x = np.zeros((cloth.n_particles, 3))
    x[: a.n_particles, :2], x[a.n_particles:, :2], x[a.n_particles:, 2] = a.uv, b.uv + 0.05, drop
    return cloth, x, np.arange(cloth.n_particles) < a.n_particles


@pytest.fixture(scope="module")
def stacked():
    cloth, x, held = _two_sheets()
    ground = (cj.Plane((0.0, 0.0, -0.05)),)
    scene = cj.Scene.build(cloth, positions=x, held=held, colliders=ground, self_collision=THICKNESS)
    return cloth, scene, cj.named_fabrics()["cotton"], held


def test_a_falling_sheet_rests_on_the_held_one_instead_of_passing_through(stacked):
    cloth, scene, cotton, held = stacked
    drape = cj.settle(scene, cotton)
    z = np.asarray(drape.positions[~held, 2])
    # kept the thickness apart (the barrier gives a little under the sheet's weight)
    assert 0.9 * THICKNESS < z.min() and z.max() < THICKNESS
    assert len(cj.crossings(drape.positions, cloth.faces)) == 0
    # without self-collision the same sheet falls through to the ground
    bare = cj.Scene.build(cloth, positions=np.asarray(scene.positions), held=held, colliders=scene.contact.colliders)
    z_bare = np.asarray(cj.settle(bare, cotton).positions[~held, 2])
    assert z_bare.max() < -0.04
    x_through = np.asarray(scene.positions).copy()
    x_through[~held, 2] = z_bare
    assert len(cj.crossings(x_through, cloth.faces)) == 0  # fallen clear through: no edge pierces
    x_through[~held, 2] = np.where(np.arange((~held).sum()) % 2 == 0, 0.005, -0.005)
    assert len(cj.crossings(x_through, cloth.faces)) > 0  # half way through: edges pierce the sheet


def test_the_implicit_gradient_through_the_self_contact_matches_finite_differences(stacked):
    cloth, scene, cotton, held = stacked
    base = cj.settle(scene, cotton).positions
    height = lambda d: jnp.mean(cj.settle(scene, cotton.replace(density=d), base).positions[~held, 2])
    g = float(jax.grad(height)(cotton.density))
    h = 1e-3 * float(cotton.density)
    fd = (float(height(cotton.density + h)) - float(height(cotton.density - h))) / (2 * h)
    assert g < 0 and abs(g - fd) <= 0.02 * abs(fd)
    # and finite with respect to the scene's own leaves (the barrier's stiffness, the areas)
    import equinox as eqx

    def height_of(scene):
        return jnp.mean(cj.settle(scene, cotton, base, max_steps=0).positions[~held, 2])

    grads = eqx.filter_grad(height_of)(scene)
    assert np.isfinite(float(grads.self_collision.stiffness)) and np.all(np.isfinite(np.asarray(grads.area)))
    assert float(grads.self_collision.stiffness) > 0  # a stiffer barrier holds the sheet higher


def test_a_simulated_drop_does_not_pass_through():
    import diffrax

    cloth, x, held = _two_sheets(drop=0.01)
    scene = cj.Scene.build(cloth, positions=x, held=held, self_collision=THICKNESS)
    cotton = cj.named_fabrics()["cotton"]
    v0 = np.where(held[:, None], 0.0, np.array([0.0, 0.0, -0.5]))  # thrown down at 0.5 m/s
    dt = 0.5 * float(cj.stable_time_step(scene, cotton))
    ts = np.linspace(0.0, 0.06, 31)
    traj = cj.simulate(scene, cotton, float(ts[-1]), dt=dt, v0=v0, saveat=diffrax.SaveAt(ts=ts))
    z = np.asarray(traj.positions)[:, ~held, 2]  # (frames, particles)
    assert z.min() > 0.0  # never through the held sheet
    assert z.mean(1).min() < 2 * THICKNESS  # and it did reach it


def test_bad_thickness_is_refused():
    cloth, x, held = _two_sheets()
    for bad in (0.0, -1e-3, float("nan")):
        with pytest.raises(ValueError, match="thickness"):
            cj.Scene.build(cloth, positions=x, held=held, self_collision=bad)
