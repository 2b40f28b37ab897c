import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import mesh

FABRIC = cj.Fabric(density=0.2, stretch=(1000.0, 400.0), shear=30.0, bend=(2e-5, 5e-6))


def flat(cloth):
    return jnp.asarray(np.concatenate([cloth.uv, np.zeros((cloth.n_particles, 1))], 1))


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@pytest.mark.parametrize("grain", [0.0, 0.3, np.pi / 2])
def test_membrane_uniaxial_stretch_energy(grain):
    cloth = mesh.rectangle(0.1, 0.06, 0.01, grain=grain)
    ss = cj.StretchShear.build(cloth, np.zeros(cloth.n_particles, bool))
    x = flat(cloth)
    assert abs(float(ss.energy(x, FABRIC))) < 1e-20
    area = 0.1 * 0.06
    eps = 1e-3
    warp = np.array([np.cos(grain), np.sin(grain), 0.0])
    weft = np.array([-np.sin(grain), np.cos(grain), 0.0])
    for direction, stiffness in ((warp, 1000.0), (weft, 400.0)):
        stretch = np.eye(3) + eps * np.outer(direction, direction)
        e = float(ss.energy(x @ stretch.T, FABRIC))
        # the other thread shortens by nothing, the shear spring sees nothing at first order
        np.testing.assert_allclose(e, 0.5 * stiffness * eps**2 * area, rtol=1e-2)


def test_membrane_shear_energy():
    cloth = mesh.rectangle(0.1, 0.1, 0.02)
    ss = cj.StretchShear.build(cloth, np.zeros(cloth.n_particles, bool))
    gamma = 1e-3
    shear = np.eye(3)
    shear[0, 1] = gamma  # x += γ y: the warp stays put, the weft tilts by γ
    e = float(ss.energy(flat(cloth) @ shear.T, FABRIC))
    np.testing.assert_allclose(e, 0.5 * 30.0 * gamma**2 * 0.01 + 0.5 * 400.0 * (gamma**2 / 2) ** 2 * 0.01, rtol=1e-3)


def test_bending_vanishes_on_affine_and_rigid_maps():
    cloth = mesh.disc(0.05, 0.008)
    bend = cj.Bending.build(cloth, np.zeros(cloth.n_particles, bool))
    x = flat(cloth)
    rng = np.random.default_rng(0)
    affine = rng.normal(size=(3, 3)) * 0.3 + np.eye(3)
    for y in (x, x @ affine.T + 0.1, x @ rotation([1, 2, 3], 0.7).T):
        assert abs(float(bend.energy(y, FABRIC))) < 1e-18
        np.testing.assert_allclose(jax.grad(bend.energy)(y, FABRIC), 0.0, atol=1e-14)


@pytest.mark.parametrize("direction", ["warp", "weft"])
def test_bending_energy_of_a_cylinder(direction):
    # z = κ s²/2 along one grain: energy ½ B κ² × area, exact for this quadratic surface
    cloth = mesh.rectangle(0.12, 0.08, 0.01)
    bend = cj.Bending.build(cloth, np.zeros(cloth.n_particles, bool))
    kappa = 0.5
    u, v = cloth.uv[:, 0], cloth.uv[:, 1]
    s = u if direction == "warp" else v
    x = jnp.asarray(np.stack([u, v, 0.5 * kappa * s**2], 1))
    b = FABRIC.bend[0] if direction == "warp" else FABRIC.bend[1]
    # interior stencils are exact; stencils with a free edge may relax the curvature across
    # it (the moment-free edge condition), which the imposed shape violates
    interior = ~np.asarray(bend.is_free).any(1)
    assert interior.sum() > 0.6 * bend.size
    e = np.asarray(bend.energies(x, FABRIC))[interior]
    np.testing.assert_allclose(e, 0.5 * b * kappa**2 * np.asarray(bend.area)[interior], rtol=1e-9)
    # edges parallel to the bending direction carry no moment: those free stencils are exact too
    assert float(bend.energy(x, FABRIC)) <= 0.5 * b * kappa**2 * 0.12 * 0.08 * (1 + 1e-12)


def test_bending_is_rotation_invariant_and_hessian_matches():
    cloth = mesh.rectangle(0.05, 0.05, 0.01)
    held = cloth.uv[:, 0] <= 0.0
    bend = cj.Bending.build(cloth, held)
    rng = np.random.default_rng(1)
    x = flat(cloth) + 1e-3 * rng.normal(size=(cloth.n_particles, 3))
    e = bend.energy(x, FABRIC)
    np.testing.assert_allclose(bend.energy(x @ rotation([0, 1, 1], 1.1).T + 0.3, FABRIC), e, rtol=1e-9)
    # the analytic per-element Hessian equals autodiff of the element energy
    generic = cj.AbstractElements.tangent_stiffness(bend, x, FABRIC)
    np.testing.assert_allclose(bend.tangent_stiffness(x, FABRIC), generic, rtol=1e-8, atol=1e-12)


def test_tangent_stiffness_is_exact_at_rest_and_psd_when_compressed():
    cloth = mesh.rectangle(0.04, 0.04, 0.02)
    ss = cj.StretchShear.build(cloth, np.zeros(cloth.n_particles, bool))
    x = flat(cloth)
    exact = cj.AbstractElements.tangent_stiffness(ss, x, FABRIC)
    np.testing.assert_allclose(ss.tangent_stiffness(x, FABRIC), exact, atol=1e-9)
    squeezed = x * jnp.array([0.9, 0.95, 1.0])
    k = ss.tangent_stiffness(squeezed, FABRIC)
    assert np.all(np.linalg.eigvalsh(np.asarray(k)) > -1e-9)
    assert np.any(np.linalg.eigvalsh(np.asarray(cj.AbstractElements.tangent_stiffness(ss, squeezed, FABRIC))) < -1e-3)


def test_springs_energy_and_dashpot():
    springs = cj.Springs([[0, 1]], rest=1.0, stiffness=100.0, damping=2.0)
    x = jnp.array([[0.0, 0.0, 0.0], [1.1, 0.0, 0.0]])
    np.testing.assert_allclose(springs.energy(x, FABRIC), 0.5 * 100 * 0.01)
    v = jnp.array([[0.0, 0.0, 0.0], [0.5, 0.3, 0.0]])
    f = springs.damping_forces(x, v)
    np.testing.assert_allclose(f, [[1.0, 0, 0], [-1.0, 0, 0]])


def test_contact_pushes_out_of_colliders():
    contact = cj.Contact([cj.Plane(), cj.Sphere((0, 0, 1.0), 0.5)], stiffness=1e6, margin=1e-3)
    x = jnp.array([[0.0, 0.0, -1e-3], [0.0, 0.0, 0.6], [5.0, 5.0, 5.0]])
    area = jnp.ones(3) * 1e-4
    f = -jax.grad(contact.energy)(x, area)
    assert f[0, 2] > 0 and f[1, 2] < 0
    np.testing.assert_allclose(f[2], 0.0, atol=1e-20)
    disc = cj.SupportDisc(0.09)
    d = disc.signed_distance(jnp.array([[0.0, 0.0, 0.01], [0.2, 0.0, -0.1], [0.0, 0.0, -0.05]]))
    np.testing.assert_allclose(d[:2], [0.01, 0.11], atol=1e-9)
    assert d[2] < 0
    cap = cj.Capsule((0, 0, 0), (1, 0, 0), 0.1)
    np.testing.assert_allclose(cap.signed_distance(jnp.array([[0.5, 0.3, 0.0]])), [0.2])
