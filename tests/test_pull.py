"""The tensile and bias-extension tests (`lab.tensile`, `lab.bias_extension`)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import lab


@pytest.mark.parametrize("mesh", ["grid", "delaunay"])
@pytest.mark.parametrize("direction", ["warp", "weft"])
def test_tensile_force_is_the_uniaxial_value(cotton, mesh, direction):
    # the model's thread energy ½ S (|∂x/∂w| − 1)² with no Poisson coupling: F = S w d / L
    # exactly (engineering strain); settled from a start that is not the answer
    cloth, scene = lab.pull_scene(0.20, 0.05, direction, None, mesh, 0)
    extensions = np.array([0.001, 0.004])
    rough = np.stack([np.asarray(scene.positions) * [1.0, 1.03, 1.0] + [[d, 0, 0]] * (cloth.uv[:, :1] >= 0.2 - 1e-9)
                      for d in extensions])
    drape = lab.tensile(cotton, direction=direction, extension=extensions, mesh=mesh, start=rough)
    assert drape.batched and drape.kind == "tensile" and np.all(np.asarray(drape.steps) > 0)
    stretch = float(cotton.stretch[0 if direction == "warp" else 1])
    np.testing.assert_allclose(drape.force, stretch * 0.05 * extensions / 0.20, rtol=1e-6)
    np.testing.assert_allclose(drape.extension, extensions)
    assert drape.unbatch(1).measures()["force_N"] == pytest.approx(stretch * 0.05 * 0.004 / 0.20, rel=1e-6)


def test_tensile_force_is_differentiable(cotton):
    def force(s_warp):
        fabric = cotton.replace(stretch=jnp.stack([s_warp, cotton.stretch[1]]))
        return lab.tensile(fabric, extension=0.002).force

    # F = S w d / L, so dF/dS = w d / L, through the settled drape's implicit gradient
    np.testing.assert_allclose(jax.grad(force)(cotton.stretch[0]), 0.05 * 0.002 / 0.20, rtol=1e-6)


def test_bias_extension_follows_the_pin_jointed_net(cotton):
    # threads 10⁴ times stiffer than the shear: the central zone shears as the net does
    fabric = cotton.replace(shear=jnp.asarray(0.5))
    extensions = np.array([0.01, 0.03, 0.045])
    drape = lab.bias_extension(fabric, extension=extensions)
    expected = lab.pin_jointed_shear_angle(0.30, 0.10, extensions)
    assert float(expected[-1]) > 30.0
    np.testing.assert_allclose(lab.shear_angle(drape), expected, atol=1.0)
    # the end zones, whose threads run into a clamp, shear less: the whole specimen's mean is lower
    assert np.all(np.asarray(lab.shear_angle(drape, "all")) < np.asarray(lab.shear_angle(drape)))
    assert np.all(np.diff(np.asarray(drape.force)) > 0)
    per_triangle = lab.shear_angle(drape.unbatch(0), "triangles")
    assert per_triangle.shape == (drape.faces.shape[-2],)


def test_the_gradient_of_a_flat_bias_specimen_a_saddle_converges(cotton):
    """Pulled on the bias, the specimen is compressed across in places: flat by symmetry,
    it is a saddle of the energy (it would wrinkle out of its plane if pushed), so its
    Hessian has no Cholesky factor. The implicit gradient of a loss that also sees the
    heights (a scan's) still converges, with no `GradientWarning`, and matches central
    differences (before 2026-12-21 it stopped at 100 CG iterations with a residual of 3–40 %)."""
    import warnings

    import equinox as eqx

    extension = 0.03
    cloth, scene = lab.pull_scene(0.30, 0.10, "bias")
    moving = cloth.uv[:, 0] >= 0.30 * (1 - 1e-9)
    clamped = eqx.tree_at(lambda s: s.positions, scene, scene.positions + np.where(moving[:, None], [extension, 0, 0], 0))
    drape = lab.bias_extension(cotton, extension=extension)
    x = drape.positions
    assert float(jnp.ptp(x[:, 2])) == 0.0
    assert not bool(clamped.layout.factorise(clamped.tangent_stiffness(x, cotton, exact=True)).ok)
    weights = jax.random.normal(jax.random.PRNGKey(0), x.shape)

    def loss(shear):
        return jnp.sum(weights * lab.bias_extension(cotton.replace(shear=shear), extension=extension).positions)

    with warnings.catch_warnings():
        warnings.simplefilter("error", cj.GradientWarning)
        gradient = float(jax.grad(loss)(cotton.shear))
    h = 1e-4 * float(cotton.shear)
    central = (float(loss(cotton.shear + h)) - float(loss(cotton.shear - h))) / (2 * h)
    assert gradient == pytest.approx(central, rel=1e-6)


def test_bias_mesh_follows_the_threads():
    cloth = cj.mesh.bias_rectangle(0.30, 0.10, 0.005)
    np.testing.assert_allclose(cloth.face_areas().sum(), 0.03, rtol=1e-12)
    e = cloth.edges()
    d = cloth.uv[e[:, 1]] - cloth.uv[e[:, 0]]
    angle = np.round(np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180, 6)
    # threads at 45° and 135°, the rhombi's diagonals along the length, and the clamp edges
    assert set(angle) == {0.0, 45.0, 90.0, 135.0}
    assert np.all(np.isclose(cloth.uv[e[angle == 90.0]][..., 0] % 0.30, 0.0))
    thread = np.isin(angle, (45.0, 135.0))
    np.testing.assert_allclose(np.linalg.norm(d[thread], axis=1), 0.10 / 28 * math.sqrt(2))


def test_pull_test_drape_round_trips_through_h5(cotton, tmp_path):
    drape = lab.tensile(cotton, extension=0.003)
    back = cj.load(drape.save(tmp_path / "pull.h5"))
    assert back.kind == "tensile" and float(back.force) == pytest.approx(float(drape.force))
    assert float(back.extension) == 0.003


@pytest.mark.parametrize("call, match", [
    (lambda f: lab.tensile(f, extension=0.0), "extension must be positive"),
    (lambda f: lab.tensile(f, extension=-0.01), "extension must be positive"),
    (lambda f: lab.tensile(f, extension=0.2), "smaller than the specimen"),
    (lambda f: lab.tensile(f, extension=float("nan")), "extension must be positive"),
    (lambda f: lab.tensile(f, extension="far"), "extension must be a length"),
    (lambda f: lab.tensile(f, extension=()), "extension is empty"),
    (lambda f: lab.tensile(f, direction="diagonal"), "direction must be one of"),
    (lambda f: lab.tensile(f, width=-0.05), "width must be a positive length"),
    (lambda f: lab.bias_extension(f, length=0.15, width=0.10), "at least twice as long"),
    (lambda f: lab.tensile(f, extension=(0.001, 0.002), start=np.zeros((5, 3))), "start must have shape"),
])
def test_pull_tests_reject_bad_input(cotton, call, match):
    with pytest.raises(ValueError, match=match):
        call(cotton)


def test_shear_angle_rejects_unknown_zone(cotton):
    drape = lab.tensile(cotton, extension=0.001)
    with pytest.raises(ValueError, match="where must be"):
        lab.shear_angle(drape, "middle")
    # along a thread nothing shears
    np.testing.assert_allclose(lab.shear_angle(drape), 0.0, atol=1e-9)
