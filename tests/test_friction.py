"""Friction of the cloth on a body: lagged Coulomb friction (IPC's), anchored per settle."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import clothjax as cj
from clothjax import mesh

FABRIC = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=2e-5)
SLOPE = np.radians(20.0)  # tan 20° = 0.364


def _on_slope(friction):
    """A 6 cm square of cloth lying on a plane tilted by SLOPE about the y axis, as deep in
    its contact margin as the normal part of its weight presses it, nothing held."""
    cloth = mesh.grid(np.linspace(0.0, 0.06, 7), np.linspace(0.0, 0.06, 7))
    normal = np.array([-np.sin(SLOPE), 0.0, np.cos(SLOPE)])
    along = np.array([np.cos(SLOPE), 0.0, np.sin(SLOPE)])
    uv = np.asarray(cloth.uv)
    margin, stiffness = 5e-4, 1e6
    # the distance d from the plane at which the penalty's pressure carries ρ g cos α
    contact = cj.Contact((cj.Plane(),), stiffness, margin)
    pushed = jax.grad(lambda d: -contact.energy(jnp.array([[0.0, 0.0, d]]), jnp.ones(1)))
    pressure = FABRIC.density * cj.GRAVITY * np.cos(SLOPE)
    distance = brentq(lambda d: float(pushed(d)) - pressure, -margin, margin, xtol=1e-14)
    x = uv[:, :1] * along + uv[:, 1:] * np.array([0.0, 1.0, 0.0]) + distance * normal
    scene = cj.Scene.build(cloth, positions=x, colliders=(cj.Plane((0.0, 0.0, 0.0), normal),),
                           contact_stiffness=stiffness, contact_margin=margin, friction=friction)
    return scene, along


def test_friction_holds_cloth_on_a_slope_below_its_angle_of_repose_and_not_above():
    for mu, holds in ((0.5, True), (0.3, False)):
        scene, along = _on_slope(mu)
        x = scene.positions
        anchored = scene.with_friction(x)
        # every particle touches the plane, and the normal forces carry the weight's normal part
        force = np.asarray(anchored.friction.normal_force)
        assert np.all(force > 0)
        weight = float(np.sum(scene.mass(FABRIC)) * cj.GRAVITY)
        np.testing.assert_allclose(force.sum(), weight * np.cos(SLOPE), rtol=1e-6)
        eq = cj.settle(anchored, FABRIC, x, max_steps=200, throw=False)
        if holds:
            slid = np.asarray(eq.positions - x) @ along
            assert bool(eq.converged)
            # it sticks: every particle within the slip length of where it was put
            assert np.max(np.abs(slid)) < cj.friction.SLIP
        else:
            # no static equilibrium: the weight's pull down the slope beats μ N
            assert not bool(eq.converged)
            assert float(np.mean(np.asarray(eq.positions - x) @ along)) < -cj.friction.SLIP


def test_without_friction_the_scene_is_unchanged_and_its_arrays_keep_their_shapes():
    scene, _ = _on_slope(0.4)
    plain, _ = _on_slope(None)
    assert plain.with_friction(plain.positions) is plain
    x = scene.positions + 1e-4
    # not anchored yet: no particle has a normal force, so no friction
    np.testing.assert_allclose(scene.potential_energy(x, FABRIC), plain.potential_energy(x, FABRIC), rtol=1e-14)
    anchored = scene.with_friction(scene.positions)
    shapes = lambda s: [a.shape for a in jax.tree.leaves(s)]
    assert shapes(anchored) == shapes(scene)  # one compiled solve for every anchoring


def test_friction_energy_stiffness_and_its_coulomb_limit():
    scene, along = _on_slope(0.4)
    f = scene.with_friction(scene.positions).friction
    free = scene.free
    eps, mu, lam = float(f.slip), float(f.coefficient), np.asarray(f.normal_force)
    # at the anchors: no energy beyond the constant, and the stiffness is the exact Hessian
    # (the stick spring 2 μ λ / ε in the tangent plane, nothing along the normal)
    x0 = f.anchors
    hessian = jax.hessian(lambda y: f.energy(y.reshape(-1, 3)))(x0.reshape(-1))
    n = x0.shape[0]
    blocks = np.asarray(hessian).reshape(n, 3, n, 3)[np.arange(n), :, np.arange(n), :]
    np.testing.assert_allclose(np.asarray(f.tangent_stiffness(x0, free)), blocks[np.asarray(free)], rtol=1e-9,
                               atol=1e-12 * blocks.max())
    normal = np.asarray(f.normals)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", blocks, normal), 0.0, atol=1e-9 * blocks.max())
    np.testing.assert_allclose(np.einsum("ni,nij,nj->n", np.broadcast_to(along, (n, 3)), blocks,
                                         np.broadcast_to(along, (n, 3))), 2 * mu * lam / eps, rtol=1e-9)
    # slid beyond ε: the force is the Coulomb limit μ λ, against the slip, whatever its length
    for slip in (2 * eps, 10 * eps):
        g = jax.grad(f.energy)(x0 + slip * jnp.asarray(along))
        np.testing.assert_allclose(np.asarray(g) @ along, mu * lam, rtol=1e-9)
    # a slip along the normal is the contact's business, not the friction's
    g = jax.grad(f.energy)(x0 + 3 * eps * jnp.asarray(normal))
    np.testing.assert_allclose(np.asarray(g), 0.0, atol=1e-12)


def test_bad_friction_is_refused():
    cloth = mesh.grid(np.linspace(0.0, 0.06, 4), np.linspace(0.0, 0.06, 4))
    with pytest.raises(ValueError, match="friction needs colliders"):
        cj.Scene.build(cloth, friction=0.3)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="friction coefficient"):
            cj.Scene.build(cloth, colliders=(cj.Plane(),), friction=bad)
    with pytest.raises(ValueError, match="slip length"):
        cj.Scene.build(cloth, colliders=(cj.Plane(),), friction=0.3, friction_slip=0.0)
