"""Colliders from meshes: the signed distance sampled on a grid, and cloth resting on it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import clothjax as cj
from clothjax.contact import GridSDF


@pytest.fixture(scope="module")
def ball():
    return GridSDF.from_mesh(trimesh.creation.icosphere(subdivisions=5, radius=0.1), spacing=0.01, padding=0.03)


def test_grid_sdf_of_a_sphere_mesh_is_the_sphere(ball):
    x = jnp.asarray(np.random.default_rng(1).uniform(-0.16, 0.16, (3000, 3)))
    exact = jnp.linalg.norm(x, axis=1) - 0.1
    d = jax.jit(lambda x: ball.signed_distance(x))(x)  # (compiled, as inside a solve)
    near = jnp.abs(exact) < 0.02  # the contact zone: exact to the mesh's faceting (~2e-5 m here)
    assert float(jnp.max(jnp.abs(d - exact)[near])) < 1e-4
    assert bool(jnp.all(jnp.sign(d) == jnp.sign(exact)))
    normal = jax.jit(jax.vmap(jax.grad(lambda y: ball.signed_distance(y[None])[0])))(x)
    assert float(jnp.max(jnp.linalg.norm(normal - x / jnp.linalg.norm(x, axis=1, keepdims=True), axis=1)[near])) < 0.02


def test_an_open_mesh_is_refused():
    open_box = trimesh.creation.box((0.1, 0.1, 0.1))
    open_box.update_faces(np.arange(len(open_box.faces)) != 0)
    with pytest.raises(ValueError, match="not closed"):
        GridSDF.from_mesh(open_box)


def test_cloth_rests_on_a_mesh_as_on_the_exact_solid(ball, cotton):
    # a strip pinned at its middle hangs over the ball on both sides (no folds: one equilibrium)
    cloth = cj.mesh.rectangle(0.24, 0.04, 0.01)
    uv = cloth.uv - [0.12, 0.02]
    cloth = cj.Cloth(uv, cloth.faces)
    held = np.linalg.norm(uv, axis=1) < 1e-9
    start = np.concatenate([uv, np.full((len(uv), 1), 0.1 + 5e-4)], 1)  # on top of the ball
    drapes = [cj.settle(cj.Scene.build(cloth, positions=start, held=held, colliders=(solid,)), cotton)
              for solid in (ball, cj.Sphere((0.0, 0.0, 0.0), 0.1))]
    on_mesh, on_sphere = (np.asarray(d.positions) for d in drapes)
    assert np.ptp(on_sphere[:, 2]) > 0.03  # it did drape over the ball
    # the same drape up to a turn about the vertical (free: one pinned particle, no friction)
    radius = lambda x: np.linalg.norm(x[:, :2], axis=1)
    assert np.max(np.abs(on_mesh[:, 2] - on_sphere[:, 2])) < 1e-4
    assert np.max(np.abs(radius(on_mesh) - radius(on_sphere))) < 1e-4
    # resting on it: within the contact margin of the true surface
    assert np.min(np.linalg.norm(on_sphere, axis=1)) > 0.1 - 1e-4


def test_isosurface_of_a_sphere_is_closed_outward_and_on_the_zero_set():
    from clothjax.sdf import isosurface

    h = 0.05
    axis = np.arange(-1.0, 1.0 + 1e-9, h)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    vertices, faces = isosurface(np.sqrt(x**2 + y**2 + z**2) - 0.7, np.array([-1.0, -1.0, -1.0]), h)
    mesh = trimesh.Trimesh(vertices, faces)  # trimesh's own clean-up keeps it closed: no zero-area faces
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 0.7**3, rel=0.02)  # > 0: the faces wind outward
    assert np.abs(np.linalg.norm(mesh.vertices, axis=1) - 0.7).max() < 0.1 * h


def test_mannequin_mesh_is_closed_and_as_tall_as_the_body():
    from clothjax.garment import Mannequin

    body = Mannequin.make()
    mesh = body.to_trimesh(0.02)
    assert mesh.is_watertight and mesh.volume > 0
    assert 1.55 < mesh.bounds[1, 2] - mesh.bounds[0, 2] < 1.72
    d = np.asarray(body.signed_distance(jnp.asarray(mesh.vertices)))
    assert np.abs(d).max() < 0.01  # the vertices lie on the skin (to the distance's accuracy)
