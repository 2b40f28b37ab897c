import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import flat

import clothjax as cj
from clothjax import mesh

FABRIC = cj.Fabric(density=0.2, stretch=(1000.0, 400.0), shear=30.0, bend=(2e-5, 5e-6))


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


def test_contact_hessian_blocks_are_the_energys_hessian():
    """The solver's Hessian products take the contact's part from its per-particle blocks:
    they must be the diagonal blocks of the full Hessian, and every other block zero."""
    from clothjax.garment import Mannequin

    body = Mannequin.make()
    contact = cj.Contact([cj.Plane(), body], stiffness=1e6, margin=1e-3)
    # particles in the margin of the floor; of the body, at the front of the torso, inside
    # the hip and on an arm; and far from both
    x = jnp.array([[0.3, 0.0, 2e-4], [0.0, -0.10477, 1.04824], [0.17477, 0.00171, 0.94295],
                   [0.40158, 0.0, 1.1522], [5.0, 5.0, 5.0]])
    depth = np.asarray(body.signed_distance(x[1:4]))
    assert np.all(np.abs(depth) < 1e-3) and depth.min() < 0  # in the margin, one inside
    area = jnp.array([1e-4, 2e-4, 3e-4, 1e-4, 1e-4])
    full = jax.hessian(lambda y: contact.energy(y.reshape(-1, 3), area))(x.reshape(-1)).reshape(5, 3, 5, 3)
    blocks = contact.hessian(x, area)
    assert np.all(np.max(np.abs(np.asarray(blocks[:4])), axis=(1, 2)) > 1.0)  # each of the four is in contact
    for i in range(5):
        for j in range(5):
            np.testing.assert_allclose(full[i, :, j, :], blocks[i] if i == j else 0.0, rtol=1e-9, atol=1e-9)


def test_contact_penalty_is_zero_beyond_the_margin_and_builds_up_c2_smoothly_over_its_onset():
    """The penetration p(s) of a particle s inside the margin: 0 for s <= 0, the full
    penalty's s - w/2 beyond the onset w, and p, p', p'' continuous at both joins (Newton's
    model of the energy ½ k p² has no jumps in its curvature)."""
    margin = 5e-4
    contact = cj.Contact([cj.Plane()], stiffness=1e6, margin=margin)
    w = float(contact.onset)
    assert w == pytest.approx(cj.contact.ONSET * margin)
    p = lambda s: contact.penetration(jnp.array([[0.0, 0.0, margin - s]]))[0]
    dp, ddp = jax.grad(p), jax.grad(jax.grad(p))
    for s in (-1e-3, -1e-9, 0.0):
        assert float(p(s)) == 0.0 and float(dp(s)) == 0.0
    for s in (w, 1.5 * w, 4 * w):
        np.testing.assert_allclose(float(p(s + 1e-9)), s + 1e-9 - 0.5 * w, rtol=1e-9)
    h = 1e-7 * w
    for join in (0.0, w):
        for f, scale in ((p, w), (dp, 1.0), (ddp, 1.0 / w)):  # each of order 1 × its scale
            np.testing.assert_allclose(float(f(join - h)), float(f(join + h)), atol=1e-5 * scale)
    # monotone: deeper is always pushed harder
    s = jnp.linspace(0.0, 2 * w, 201)
    force = jax.vmap(lambda s: p(s) * dp(s))(s)
    assert np.all(np.diff(np.asarray(force)) > 0)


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
