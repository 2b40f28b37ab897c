"""Tethers: springs from particles to fixed points, the guide that pulls a drape onto a scan."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import lab

FABRIC = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=2e-5)


def _strip():
    """A 15 cm cantilever strip: a scene without contact (its tethers need their own slots)."""
    _, scene = lab.cantilever_scene()
    assert scene.contact_slots is None
    return scene


def test_tether_energy_and_stiffness_are_the_springs():
    scene = _strip()
    rng = np.random.default_rng(0)
    targets = np.asarray(scene.positions) + rng.normal(0.0, 1e-3, scene.positions.shape)
    weight = rng.uniform(0.0, 1.0, scene.n_particles)
    tethered = scene.tethered(targets, 2e3, weight)
    with pytest.raises(ValueError, match="tethers need a stiffness"):
        scene.tethered(targets)
    x = jnp.asarray(scene.positions) + 1e-3
    area = np.asarray(scene.area)
    expected = 0.5 * 2e3 * np.sum(area * weight * np.sum((np.asarray(x) - targets) ** 2, 1))
    added = tethered.potential_energy(x, FABRIC) - scene.potential_energy(x, FABRIC)
    np.testing.assert_allclose(added, expected, rtol=1e-12)
    # the tangent stiffness gains exactly the energy's Hessian, k A w on each free DOF's diagonal
    gained = np.asarray(tethered.tangent_stiffness(x, FABRIC) - scene.tangent_stiffness(x, FABRIC))
    free = np.asarray(scene.free)
    hessian = jax.hessian(lambda q: tethered.tethers.energy(scene.expand(q), scene.area))(x[free])
    n = 3 * len(free)
    diagonal = np.asarray(scene.diagonal_slots)
    np.testing.assert_allclose(gained[diagonal], np.diag(np.asarray(hessian).reshape(n, n)), rtol=1e-7)
    np.testing.assert_allclose(np.asarray(hessian).reshape(n, n), np.diag(gained[diagonal]), atol=1e-12)
    assert np.abs(np.delete(gained, diagonal)).max() == 0.0
    with pytest.raises(ValueError, match="tether targets must have shape"):
        scene.tethered(targets[:-1], 1e3)


def test_a_tethered_strip_stays_at_its_targets_and_released_settles_as_without():
    """Tethered to its flat start by k = 10⁵ N/m³, a strip that droops 5 cm on its own sinks
    by about its weight per area over k (20 µm; as a beam on an elastic foundation, a few
    per cent more next to the clamp); released, it settles exactly where an untethered
    solve does."""
    scene = _strip()
    k = 1e5
    held = cj.settle(scene.tethered(scene.positions, k), FABRIC)
    drop = -np.asarray(held.positions)[:, 2].min()
    assert 0.9 < drop / (FABRIC.density * cj.GRAVITY / k) < 1.1
    released = cj.settle(scene.tethered(None), FABRIC, held.positions)
    plain = cj.settle(scene, FABRIC)
    assert -np.asarray(plain.positions)[:, 2].min() > 0.03
    np.testing.assert_allclose(released.positions, plain.positions, atol=1e-7)
