"""Explicit springs: the two storage layouts agree, forces derive from the energy, and a
classic mass-spring net (NVIDIA Warp's cloth benchmark scene) runs as Warp runs it."""

import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import warp_cloth  # noqa: E402


def grid_springs(dim=6, seed=0):
    positions, pairs, rest, held, _ = warp_cloth.warp_grid(dim)
    rng = np.random.default_rng(seed)
    k = rng.uniform(500, 1500, len(pairs))
    c = rng.uniform(0, 20, len(pairs))
    x = jnp.asarray(positions + rng.normal(0, 0.01, positions.shape))
    v = jnp.asarray(rng.normal(0, 0.1, positions.shape))
    return cj.Springs(pairs, rest, k, c), x, v


def test_offset_layout_is_the_same_springs():
    pairs, x, v = grid_springs()
    offsets = pairs.by_offset()
    assert isinstance(offsets, cj.OffsetSprings) and len(offsets.offsets) == 6
    np.testing.assert_allclose(offsets.forces(x, v), pairs.forces(x, v), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(offsets.energy(x), pairs.energy(x, None), rtol=1e-12)
    np.testing.assert_allclose(offsets.tangent_stiffness(x, None), pairs.tangent_stiffness(x, None), rtol=1e-12)


def test_spring_forces_are_minus_the_energy_gradient_plus_dashpots():
    springs, x, v = grid_springs(dim=4)
    elastic = -jax.grad(lambda y: springs.energy(y, None))(x)
    np.testing.assert_allclose(springs.forces(x, jnp.zeros_like(v)), elastic, rtol=1e-10, atol=1e-12)
    i, j = np.asarray(springs.index).T
    d = np.asarray(x[j] - x[i])
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    f = (np.asarray(springs.damping) * np.sum(np.asarray(v[j] - v[i]) * n, 1))[:, None] * n
    expected = np.zeros(x.shape)
    np.add.at(expected, i, f)
    np.add.at(expected, j, -f)
    np.testing.assert_allclose(springs.damping_forces(x, v), expected, rtol=1e-10, atol=1e-12)


def test_irregular_springs_keep_the_pair_layout():
    rng = np.random.default_rng(0)
    pairs = rng.choice(200, size=(150, 2), replace=True)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    springs = cj.Springs(pairs, 0.1, 100.0)
    assert springs.by_offset() is springs


def warp_reference(dim, frames):
    """Warp's benchmark kernels (eval_springs, integrate_particles) in numpy, float32."""
    positions, pairs, rest, held, _ = warp_cloth.warp_grid(dim)
    x = positions.astype(np.float32)
    v = np.zeros_like(x)
    w = np.where(held, 0.0, 1.0 / warp_cloth.MASS).astype(np.float32)
    i, j = pairs.T
    rest = rest.astype(np.float32)
    h = np.float32(1.0 / (warp_cloth.FPS * warp_cloth.SUBSTEPS))
    g = np.where(w[:, None] > 0, np.array([0, warp_cloth.GRAVITY_Y, 0], np.float32), 0).astype(np.float32)
    for _ in range(frames * warp_cloth.SUBSTEPS):
        xij, vij = x[i] - x[j], v[i] - v[j]
        length = np.linalg.norm(xij, axis=1)
        d = xij / length[:, None]
        fs = d * (warp_cloth.STIFFNESS * (length - rest) + warp_cloth.DAMPING * np.sum(d * vij, 1))[:, None]
        f = np.zeros_like(x)
        np.add.at(f, i, -fs)
        np.add.at(f, j, fs)
        v = v + (f * w[:, None] + g) * h
        x = x + v * h
    return x


def test_warp_benchmark_scene_runs_as_warp_runs_it():
    scene, fabric, _, _ = warp_cloth.clothjax_scene(8)
    assert scene.positions.dtype == jnp.float32 and isinstance(scene.springs, cj.OffsetSprings)
    final = warp_cloth.clothjax_final(scene, fabric, 10)
    assert final.dtype == jnp.float32
    reference = warp_reference(8, 10)
    assert np.max(np.abs(reference[[0, 7]] - np.asarray(final)[[0, 7]])) == 0.0  # the held corners
    assert np.max(np.linalg.norm(np.asarray(final) - reference, axis=1)) < 1e-4
    assert np.min(reference[:, 1]) < -0.1  # it fell (free fall: 0.136 m in 1/6 s)


def test_spring_net_needs_springs():
    cloth = cj.mesh.rectangle(0.1, 0.1, 0.05)
    with pytest.raises(cj.MeshError, match="nothing holds the cloth together"):
        cj.Scene.build(cloth, membrane=False)


def test_spring_force_jacobian_matches_finite_differences():
    # gradients through a simulation differentiate the forces, dashpots included; the
    # offset layout's reverse derivative is written by hand
    rng = np.random.default_rng(3)
    for springs, x, v in (grid_springs(dim=4, seed=2), (lambda s, x, v: (s.by_offset(), x, v))(*grid_springs(dim=4, seed=2))):
        params = (x, v, springs.stiffness, springs.rest, springs.damping)

        def f(x, v, k, rest, c):
            return eqx.tree_at(lambda s: (s.stiffness, s.rest, s.damping), springs, (k, rest, c)).forces(x, v)

        out, pullback = jax.vjp(f, *params)
        w = jnp.asarray(rng.normal(size=out.shape))
        cotangents = pullback(w)
        for i, p in enumerate(params):
            u = jnp.asarray(rng.normal(size=p.shape))
            eps = 1e-6 * (1.0 if i < 2 else float(jnp.max(jnp.abs(p))) + 1e-3)
            shifted = lambda e: f(*[q + e * u if j == i else q for j, q in enumerate(params)])
            fd = jnp.vdot(w, (shifted(eps) - shifted(-eps)) / (2 * eps))
            np.testing.assert_allclose(jnp.vdot(cotangents[i], u), fd, rtol=1e-6, atol=1e-6)


def test_zero_length_springs_are_smooth_where_their_ends_meet():
    """A seam spring (rest length 0) is ½k|Δx|²: finite force, Hessian kI ⊗ [[1, −1], [−1, 1]],
    and a tangent stiffness equal to it, also with both ends at one point."""
    seam = cj.Springs([[0, 1]], 0.0, 40.0)
    d = jnp.array([0.3, -0.2, 0.5])
    for x in (jnp.zeros((2, 3)), jnp.stack([jnp.zeros(3), d])):
        energy = lambda y: seam.energy(y.reshape(2, 3), None)
        assert float(energy(x.reshape(-1))) == pytest.approx(20.0 * float(jnp.sum((x[1] - x[0]) ** 2)))
        np.testing.assert_allclose(jax.grad(energy)(x.reshape(-1)).reshape(2, 3),
                                   40.0 * jnp.stack([x[0] - x[1], x[1] - x[0]]), atol=1e-12)
        expected = 40.0 * np.kron(np.array([[1.0, -1.0], [-1.0, 1.0]]), np.eye(3))
        np.testing.assert_allclose(jax.hessian(energy)(x.reshape(-1)), expected, atol=1e-9)
        np.testing.assert_allclose(seam.tangent_stiffness(x, None)[0], expected, atol=1e-9)
        np.testing.assert_allclose(seam.forces(x, jnp.zeros_like(x)), -jax.grad(energy)(x.reshape(-1)).reshape(2, 3),
                                   atol=1e-12)
