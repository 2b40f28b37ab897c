"""The equilibrium solver against the heavy elastica, finite differences and batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import heavy_elastica_chord_angle

import clothjax as cj
from clothjax import lab

L, RHO = 0.15, 0.2


def strip_fabric(gamma, stretch=5000.0):
    # Γ = ρ g L³ / B; the membrane is stiff enough to be inextensible at this load
    return cj.Fabric(density=RHO, stretch=stretch, shear=50.0, bend=RHO * cj.GRAVITY * L**3 / gamma)


@pytest.mark.parametrize("gamma", [1.0, 3.0, 8.0, 15.0, 30.0])
def test_cantilever_matches_heavy_elastica(gamma):
    drape = lab.cantilever(strip_fabric(gamma))
    assert bool(drape.converged)
    error = float(lab.chord_angle(drape)) - heavy_elastica_chord_angle(gamma)
    assert abs(error) < 0.5, error


def test_peirce_chord_angle_at_gamma_8():
    # Peirce: the strip reaches the 41.5° incline when its overhang is twice the bending length
    c = 0.02
    fabric = cj.Fabric.from_cantilever(bending_length=c, gsm=200, stretch=5000.0, shear=50.0)
    drape = lab.cantilever(fabric, length=2 * c, width=0.01, resolution=0.001)
    assert abs(float(lab.chord_angle(drape)) - 41.5) < 0.1
    assert abs(heavy_elastica_chord_angle(8.0) - 41.5) < 0.05


def test_small_load_tip_drop_is_gamma_over_8():
    drape = lab.cantilever(strip_fabric(0.05))
    np.testing.assert_allclose(float(lab.tip_drop(drape)) / L, 0.05 / 8, rtol=2e-3)


def test_refinement_converges_at_second_order():
    gamma = 20.0
    exact = heavy_elastica_chord_angle(gamma)
    errors = [abs(float(lab.chord_angle(lab.cantilever(strip_fabric(gamma), resolution=h))) - exact)
              for h in (0.01, 0.005, 0.0025)]
    assert errors[0] > errors[1] > errors[2]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 1.7), orders


def test_weft_strip_uses_weft_rigidity():
    aniso = cj.Fabric(density=RHO, stretch=(5000.0, 4000.0), shear=50.0, bend=(4e-5, 1e-5))
    weft_only = cj.Fabric(density=RHO, stretch=4000.0, shear=50.0, bend=1e-5)
    a = lab.chord_angle(lab.cantilever(aniso, length=0.05, direction="weft"))
    b = lab.chord_angle(lab.cantilever(weft_only, length=0.05, direction="warp"))
    np.testing.assert_allclose(a, b, atol=0.05)
    assert float(lab.chord_angle(lab.cantilever(aniso, length=0.05, direction="warp"))) < float(a) - 10


@pytest.mark.parametrize("name", ["bend", "density", "stretch"])
def test_gradient_matches_central_differences(name):
    base = dict(density=RHO, stretch=(300.0, 200.0), shear=5.0, bend=RHO * cj.GRAVITY * L**3 / 8)

    def tip_drop(log_scale):
        kw = dict(base)
        kw[name] = jnp.exp(log_scale) * jnp.asarray(base[name])
        return lab.tip_drop(lab.cantilever(cj.Fabric(**kw), rtol=1e-10))

    grad = jax.grad(tip_drop)(0.0)
    h = 1e-4
    fd = (tip_drop(h) - tip_drop(-h)) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-2)
    assert abs(float(fd)) > 1e-6  # a real sensitivity, not a zero matched to a zero


def test_gradient_of_a_drape_settled_earlier():
    # max_steps=0 takes the start as the equilibrium: the same implicit gradient as the
    # full solve, and an unsettled start is reported as such
    fabric = strip_fabric(8.0)
    settled = lab.cantilever(fabric).positions
    drop = lambda f, **kw: lab.tip_drop(lab.cantilever(f, **kw))
    full = jax.grad(lambda b: drop(fabric.replace(bend=b)))(fabric.bend)
    again = jax.grad(lambda b: drop(fabric.replace(bend=b), start=settled, max_steps=0))(fabric.bend)
    np.testing.assert_allclose(again, full, rtol=1e-6)
    assert abs(float(full[0])) > 0
    unsettled = lab.cantilever(fabric, start=lab.cantilever(strip_fabric(2.0)).positions, max_steps=0, throw=False)
    assert not bool(unsettled.converged) and int(unsettled.steps) == 0


def test_vmap_batch_equals_loop():
    fabrics = [strip_fabric(g) for g in (2.0, 8.0, 20.0)]
    batched = jax.vmap(lambda f: lab.cantilever(f).positions)(cj.Fabric.stack(fabrics))
    for i, f in enumerate(fabrics):
        np.testing.assert_allclose(batched[i], lab.cantilever(f).positions, atol=1e-10)


def test_non_convergence_raises_and_reports():
    fabric = strip_fabric(30.0)
    with pytest.raises(Exception, match="did not reach equilibrium"):
        lab.cantilever(fabric, max_steps=1).positions.block_until_ready()
    drape = lab.cantilever(fabric, max_steps=1, throw=False)
    assert not bool(drape.converged)


@pytest.mark.slow
def test_cusick_solves_do_not_hang_on_one_core():
    """Two Cusick solves at different resolutions in a process pinned to one core: with
    JAX's CPU async dispatch on, the second one hung in a banded-solve callback in 2 of 3
    runs (jax-ml/jax#25861); clothjax turns async dispatch off when it is imported."""
    import subprocess
    import sys

    script = (
        "import os; os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})\n"
        "import clothjax as cj; from clothjax import lab\n"
        "f = cj.named_fabrics()['cotton']\n"
        "for _ in range(2): lab.cusick(f, resolution=lab.CUSICK_PATTERN_SPACING)\n"
        "for seed in range(2): lab.cusick(f, seed=seed)\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, timeout=240)


def test_max_move_bounds_every_step_and_reaches_the_same_equilibrium():
    """`max_move` holds each particle to that distance per Newton step (here 1 mm: a strip
    whose tip drops 5 cm), and the solve still ends where the unbounded one does."""
    fabric = strip_fabric(8.0)
    _, scene = lab.cantilever_scene()
    x = scene.positions
    for _ in range(3):  # one step at a time, each from where the last ended (one program)
        eq = cj.settle(scene, fabric, x, max_steps=1, throw=False, max_move=1e-3)
        moved = np.linalg.norm(np.asarray(eq.positions) - np.asarray(x), axis=1).max()
        assert 0.5e-3 < moved <= 1e-3 + 1e-12
        x = eq.positions
    with pytest.raises(ValueError, match="max_move must be a positive length"):
        cj.settle(scene, fabric, max_move=-1e-3)
    bounded = cj.settle(scene, fabric, max_steps=400, max_move=1e-3)
    free = cj.settle(scene, fabric)
    assert int(bounded.steps) > 50 > int(free.steps)
    np.testing.assert_allclose(bounded.positions, free.positions, atol=1e-7)
