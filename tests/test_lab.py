import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import lab

COARSE = 0.012  # a quick Cusick mesh for tests


@pytest.fixture(scope="module")
def cusick_drape(cotton):
    return lab.cusick(cotton, resolution=COARSE)


def test_flat_specimen_has_drape_coefficient_one():
    cloth, scene = lab.cusick_scene(0.30, 0.18, COARSE, 0.0)
    d = lab._drape(scene, cloth, cj.named_fabrics()["cotton"],
                   cj.Equilibrium(scene.positions, jnp.asarray(0), jnp.asarray(0.0), jnp.asarray(True)),
                   "cusick", {"specimen_diameter": 0.30, "support_diameter": 0.18})
    # the flat mesh is the rim polygon: its area is within the polygon error of the circle
    np.testing.assert_allclose(lab.drape_coefficient(d), 1.0, atol=3e-3)
    np.testing.assert_allclose(lab.shadow_area(d), cloth.face_areas().sum(), rtol=1e-4)  # 360-ray quadrature
    assert lab.node_count(d) == 0


def test_shadow_of_a_star(cotton):
    # an analytic star-shaped outline: r(θ) = 0.12 + 0.01 cos 6θ
    theta = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    r = 0.12 + 0.01 * np.cos(6 * theta)
    ring = np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros_like(r)], 1)
    pts = np.concatenate([np.zeros((1, 3)), ring])
    faces = np.stack([np.zeros(720, int), np.arange(1, 721), np.roll(np.arange(1, 721), -1)], 1)
    d = cj.drape.as_drape(pts, faces, pts[:, :2], cotton)
    d = cj.Drape(d.positions, d.faces, d.uv, d.fabric, d.held, d.steps, d.residual, d.converged, "cusick",
                 (("specimen_diameter", 0.30), ("support_diameter", 0.18)))
    np.testing.assert_allclose(lab.shadow_area(d), np.pi * (0.12**2 + 0.01**2 / 2), rtol=1e-4)
    assert lab.node_count(d) == 6


def test_count_nodes_of_a_noisy_outline():
    # 7 folds of ±8 mm under 1.5 mm noise: noise peaks count unless smoothed
    theta = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    r = 0.13 + 0.008 * np.cos(7 * theta + 0.3) + np.random.default_rng(0).normal(0, 1.5e-3, 360)
    assert lab.count_nodes(r, smooth=7) == 7
    assert lab.count_nodes(r) > 7
    assert lab.count_nodes(np.full(360, 0.13)) == 0


def test_cusick_drape_is_plausible(cusick_drape):
    d = cusick_drape
    assert bool(d.converged)
    dc = float(lab.drape_coefficient(d))
    assert 0.3 < dc < 0.95
    assert 4 <= lab.node_count(d) <= 12
    x = np.asarray(d.positions)
    held = np.asarray(d.held)
    np.testing.assert_allclose(x[held, 2], 0.0)  # the clamp holds the centre flat
    assert x[~held, 2].min() < -0.01  # the overhang hangs down
    # nothing goes through the support disc
    r = np.linalg.norm(x[:, :2], axis=1)
    assert not np.any((r < 0.09 - 1e-3) & (x[:, 2] < -1e-3))


def test_drape_coefficient_is_differentiable(cotton):
    def dc(log_bend):
        f = cotton.replace(bend=cotton.bend * jnp.exp(log_bend))
        return lab.drape_coefficient(lab.cusick(f, resolution=COARSE))

    g = jax.grad(dc)(0.0)
    assert float(g) > 0  # stiffer fabric drapes less


def test_cusick_rejects_bad_geometry(cotton):
    with pytest.raises(ValueError, match="smaller than the specimen"):
        lab.cusick(cotton, specimen_diameter=0.18, support_diameter=0.2)
    with pytest.raises(ValueError, match="resolution"):
        lab.cusick(cotton, resolution=-1.0)
    with pytest.raises(ValueError, match="direction"):
        lab.cantilever(cotton, direction="diagonal")
    with pytest.raises(ValueError, match="length"):
        lab.cantilever(cotton, length=float("nan"))


def test_measures_and_heavy_elastica_helper():
    nodes = lab.heavy_elastica(jnp.asarray(8.0))
    angle = np.degrees(np.arctan2(nodes[-1, 1], nodes[-1, 0]))
    assert abs(angle - 41.5) < 0.2
    batch = jax.vmap(lab.heavy_elastica)(jnp.array([1.0, 8.0]))
    assert batch.shape == (2, 49, 2)


def test_lab_scenes_work_under_jit_on_a_cold_cache(cotton):
    # a geometry no other test builds: its scene is first built while jit traces
    tip = lambda f: lab.tip_drop(lab.cantilever(f, length=0.0731, resolution=0.01))
    jitted = jax.jit(tip)(cotton)
    np.testing.assert_allclose(float(jitted), float(tip(cotton)), rtol=1e-9)


def test_turned_cusick_meshes_share_one_banded_layout():
    # the layout is static: equal layouts let fits over several seeds reuse one compiled solve
    layouts = set()
    for seed in (0, 1, 3, 1002):
        _, scene = lab.cusick_scene(0.30, 0.18, None, lab.cusick_rotation(seed))
        layouts.add(scene.layout)
    assert len(layouts) == 1
