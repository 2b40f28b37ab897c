"""Bending on any triangulation: exactness, invariances, the Hessian parts, convergence."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import flat, heavy_elastica_chord_angle, rotation

import clothjax as cj
from clothjax import lab, mesh

FABRIC = cj.Fabric(density=0.2, stretch=(1000.0, 400.0), shear=30.0, bend=(2e-5, 5e-6))


def irregular(grain=0.0):
    box = [[0.0, 0.0], [0.12, 0.0], [0.12, 0.08], [0.0, 0.08]]
    return mesh.triangulate(box, 0.01, points=mesh.jittered_points((0, 0), (0.12, 0.08), 0.01, seed=3), grain=grain)


MESHES = {
    "grid": lambda grain=0.0: mesh.rectangle(0.12, 0.08, 0.01, grain=grain),
    "delaunay": irregular,
    "quality": lambda grain=0.0: mesh.triangulate([[0, 0], [0.12, 0], [0.12, 0.08], [0, 0.08]], 0.01, grain=grain),
}


@pytest.mark.parametrize("kind", ["grid", "delaunay"])
def test_bending_vanishes_on_affine_and_rigid_maps(kind):
    cloth = MESHES[kind]()
    bend = cj.Bending.build(cloth, np.zeros(cloth.n_particles, bool))
    x = flat(cloth)
    rng = np.random.default_rng(0)
    affine = rng.normal(size=(3, 3)) * 0.3 + np.eye(3)
    for y in (x, x @ affine.T + 0.1, x @ rotation([1, 2, 3], 0.7).T):
        assert abs(float(bend.energy(y, FABRIC))) < 1e-18
        np.testing.assert_allclose(jax.grad(bend.energy)(y, FABRIC), 0.0, atol=1e-14)


@pytest.mark.parametrize("kind", list(MESHES))
@pytest.mark.parametrize("grain", [0.0, 0.4])
def test_bending_energy_is_exact_for_quadratic_surfaces(kind, grain):
    # the recovered gradients, their interpolant and the edge residuals are exact for
    # quadratics on any mesh, free edges included: ½ ∫ (B_w κ_ww² + 2√(B_w B_f) κ_wf² + B_f κ_ff²)
    cloth = MESHES[kind](grain)
    bend = cj.Bending.build(cloth, np.zeros(cloth.n_particles, bool))
    area = cloth.face_areas().sum()
    bw, bf = np.asarray(FABRIC.bend)
    c, s = np.cos(grain), np.sin(grain)
    w = cloth.uv @ np.array([c, s])
    f = cloth.uv @ np.array([-s, c])
    for z, density in ((0.5 * 0.7 * w**2, 0.5 * bw * 0.7**2), (0.5 * 0.7 * f**2, 0.5 * bf * 0.7**2),
                       (0.3 * w * f, 0.5 * 2 * np.sqrt(bw * bf) * 0.3**2)):
        x = jnp.asarray(np.stack([cloth.uv[:, 0], cloth.uv[:, 1], z], 1))
        np.testing.assert_allclose(float(bend.energy(x, FABRIC)), density * area, rtol=1e-9)


def test_bending_is_invariant_and_its_hessian_parts_are_exact():
    cloth = irregular(0.3)
    held = cloth.uv[:, 0] <= 1e-9
    bend = cj.Bending.build(cloth, held)
    rng = np.random.default_rng(1)
    x = flat(cloth) + 1e-3 * rng.normal(size=(cloth.n_particles, 3))
    e = bend.energy(x, FABRIC)
    np.testing.assert_allclose(bend.energy(x @ rotation([0, 1, 1], 1.1).T + 0.3, FABRIC), e, rtol=1e-9)
    # the energy is ½ Σ_c x_cᵀ (Σ_a w_a Q_a) x_c
    pairs, values = bend.stiffness_parts(cloth.n_particles)
    q = np.asarray(cj.Bending.curvature_weights(FABRIC)) @ values
    xn = np.asarray(x)
    quadratic = 0.5 * np.sum(q * np.sum(xn[pairs[:, 0]] * xn[pairs[:, 1]], 1))
    np.testing.assert_allclose(quadratic, float(e), rtol=1e-9)
    # and the element energies' autodiff Hessian is that matrix's
    h = jax.hessian(lambda y: bend.energy(y.reshape(-1, 3), FABRIC))(x.reshape(-1))
    dense = np.zeros((cloth.n_particles, cloth.n_particles))
    np.add.at(dense, (pairs[:, 0], pairs[:, 1]), q)
    np.testing.assert_allclose(np.asarray(h), np.kron(dense, np.eye(3)), atol=1e-12 * np.abs(dense).max())


def test_bending_does_not_depend_on_particle_order():
    cloth = irregular()
    perm = np.random.default_rng(2).permutation(cloth.n_particles)
    inverse = np.argsort(perm)
    shuffled = mesh.Cloth(cloth.uv[perm], inverse[cloth.faces], cloth.grain)
    held = cloth.uv[:, 0] <= 1e-9
    x = flat(cloth) + 1e-3 * np.random.default_rng(3).normal(size=(cloth.n_particles, 3))
    a = cj.Bending.build(cloth, held).energy(x, FABRIC)
    b = cj.Bending.build(shuffled, held[perm]).energy(x[perm], FABRIC)
    np.testing.assert_allclose(b, a, rtol=1e-12)


@pytest.mark.parametrize("gamma", [2.0, 30.0])
def test_irregular_cantilever_matches_heavy_elastica(gamma):
    fabric = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=0.2 * cj.GRAVITY * 0.15**3 / gamma)
    drape = lab.cantilever(fabric, mesh="delaunay", mesh_seed=1)
    error = float(lab.chord_angle(drape)) - heavy_elastica_chord_angle(gamma)
    assert abs(error) < 0.5, error


def test_bending_derivatives_on_rows_match_the_elements():
    """The energy's x-derivative is H x on the Hessian's padded rows; every derivative
    (batched over fabrics, mixed second ones, in the elements' own leaves) is the element
    sums' own."""
    cloth = irregular()
    bend = cj.Bending.build(cloth, cloth.uv[:, 0] <= 1e-9)
    x = jnp.asarray(flat(cloth)) + 1e-3 * jnp.asarray(np.random.default_rng(4).normal(size=(cloth.n_particles, 3)))
    fabric = lambda b: FABRIC.replace(bend=b)
    on_rows = lambda y, b: bend.energy(y, fabric(b))
    summed = lambda y, b: jnp.sum(bend.energies(y, fabric(b)))
    bends = jnp.array([[2e-5, 5e-6], [1e-5, 3e-5]])
    for a, b in zip(jax.vmap(jax.grad(on_rows, argnums=(0, 1)), (None, 0))(x, bends),
                    jax.vmap(jax.grad(summed, argnums=(0, 1)), (None, 0))(x, bends)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * float(jnp.max(jnp.abs(b))))
    mixed = lambda energy: jax.grad(lambda b: jnp.sum(jax.grad(energy)(x, b) ** 2))(bends[0])
    np.testing.assert_allclose(mixed(on_rows), mixed(summed), rtol=1e-9)
    leaves = lambda energy: eqx.filter_grad(energy)(bend)
    a = leaves(lambda m: m.energy(x, FABRIC))
    b = leaves(lambda m: jnp.sum(m.energies(x, FABRIC)))
    for name in ("stencil", "area", "rigidity"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-30)
