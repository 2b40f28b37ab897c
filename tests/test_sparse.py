"""The sparse Cholesky (CHOLMOD) against dense algebra and against the banded solver."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import lab
from clothjax.sparse import SparseLayout


def random_spd(n, seed=0):
    rng = np.random.default_rng(seed)
    a = np.where(rng.random((n, n)) < 0.1, rng.normal(size=(n, n)), 0.0)
    a = a + a.T
    return a + (np.abs(a).sum(1).max() + 1) * np.eye(n)


def stored(layout, a):
    p, q = np.nonzero(a)
    flat = np.zeros(layout.size)
    np.add.at(flat, layout.slots(p, q), a[p, q])
    return jnp.asarray(flat)


def test_factor_and_solve_match_dense():
    n = 80
    a = random_spd(n)
    layout = SparseLayout.from_pairs(n, np.stack(np.nonzero(a), 1))
    flat = stored(layout, a)
    b = np.random.default_rng(1).normal(size=n)
    factor = jax.jit(layout.factorise)(flat)
    assert bool(factor.ok)
    np.testing.assert_allclose(jax.jit(lambda f, r: f.solve(r))(factor, jnp.asarray(b)), np.linalg.solve(a, b),
                               rtol=1e-10)
    # a new factorisation of the same pattern with other values (numeric refactorisation)
    a2 = a + np.diag(np.arange(n, dtype=float))
    np.testing.assert_allclose(layout.factorise(stored(layout, a2)).solve(jnp.asarray(b)), np.linalg.solve(a2, b),
                               rtol=1e-10)
    assert not bool(layout.factorise(stored(layout, a - 2 * np.abs(a).sum(1).max() * np.eye(n))).ok)
    # the same pattern is one layout (scenes of one mesh share compiled solvers)
    assert SparseLayout.from_pairs(n, np.stack(np.nonzero(a), 1)) == layout


def test_vmapped_factorisations_stay_apart():
    n = 30
    mats = np.stack([random_spd(n, seed=s) for s in range(5)])
    layout = SparseLayout.from_pairs(n, np.stack(np.nonzero(mats.sum(0)), 1))
    flats = jnp.stack([stored(layout, m) for m in mats])
    b = jnp.ones(n)
    x = jax.vmap(lambda f: layout.factorise(f).solve(b))(flats)
    np.testing.assert_allclose(x, np.stack([np.linalg.solve(m, np.ones(n)) for m in mats]), rtol=1e-10)


def test_settle_is_the_same_with_either_solver(cotton):
    fabric = cotton.replace(bend=2e-5)
    cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", 0)
    x0 = lab.cantilever_start(cloth, fabric, 0.05, 0.0)
    results = {}
    for solver in ("banded", "sparse"):
        scene = cj.Scene.build(cloth, held=cloth.uv[:, 0] <= 1e-9, solver=solver)
        results[solver] = cj.settle(scene, fabric, x0)
    assert isinstance(scene.layout, SparseLayout)
    np.testing.assert_allclose(results["sparse"].positions, results["banded"].positions, atol=1e-9)
    # and the implicit gradients agree
    tip = lambda scene, f: cj.settle(scene, f, x0).positions[:, 2].min()
    grads = [jax.grad(tip, argnums=1)(cj.Scene.build(cloth, held=cloth.uv[:, 0] <= 1e-9, solver=s), fabric).bend
             for s in ("banded", "sparse")]
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-6)


def test_settle_does_not_depend_on_particle_order(cotton):
    fabric = cotton.replace(bend=2e-5)
    a = lab.cantilever(fabric, length=0.05, mesh="delaunay")
    cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", 0)
    perm = np.random.default_rng(0).permutation(cloth.n_particles)
    shuffled = cj.Cloth(cloth.uv[perm], np.argsort(perm)[cloth.faces])
    scene = cj.Scene.build(shuffled, held=shuffled.uv[:, 0] <= 1e-9, solver="sparse")
    x0 = lab.cantilever_start(shuffled, fabric, 0.05, 0.0)
    b = cj.settle(scene, fabric, x0)
    np.testing.assert_allclose(np.asarray(b.positions), np.asarray(a.positions)[perm], atol=1e-8)


def test_scene_rejects_unknown_solver():
    with pytest.raises(ValueError, match="solver"):
        cj.Scene.build(cj.mesh.rectangle(0.1, 0.1, 0.05), solver="dense")


def test_structured_preconditioner_gives_the_same_drape_and_gradient(cotton):
    """The six-particle bending stands in for the consistent one only inside the factor:
    the drape and its implicit gradient are those of the exact Hessian."""
    fabric = cotton.replace(bend=jnp.array([2e-5, 1e-5]))
    cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", 1)
    held = cloth.uv[:, 0] <= 1e-9
    x0 = lab.cantilever_start(cloth, fabric, 0.05, 0.0)
    scenes = {p: cj.Scene.build(cloth, held=held, solver="sparse", preconditioner=p) for p in ("exact", "structured")}
    assert scenes["exact"].bending_preconditioner is None
    assert isinstance(scenes["structured"].bending_preconditioner, cj.StructuredBending)
    assert scenes["structured"].layout.nnz < 0.6 * scenes["exact"].layout.nnz
    tip = lambda scene, f: cj.settle(scene, f, x0).positions[:, 2].min()
    values = {p: jax.value_and_grad(tip, argnums=1)(s, fabric) for p, s in scenes.items()}
    np.testing.assert_allclose(values["structured"][0], values["exact"][0], atol=1e-9)
    np.testing.assert_allclose(values["structured"][1].bend, values["exact"][1].bend, rtol=1e-6)
    # the explicit step bound still sees the consistent bending, not its stand-in (summing
    # the bending's rows apart from the membrane's can only make it more conservative)
    bound, exact = (float(cj.stable_time_step(scenes[p], fabric)) for p in ("structured", "exact"))
    assert 0.99 * exact <= bound <= exact


def test_an_implicit_gradient_whose_solve_did_not_converge_is_reported(cotton, monkeypatch):
    """The implicit gradient's CG is checked on the host after it stops: with the structured
    stand-in as preconditioner it converges well within its iterations (no warning); allowed
    a single iteration it cannot, and the gradient comes with a `GradientWarning` naming
    the residual."""
    import warnings

    from clothjax import solve

    fabric = cotton.replace(bend=jnp.array([2e-5, 1e-5]))

    def gradient(seed):  # a mesh of its own per case: a new program, traced with the setting of the time
        cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", seed)
        scene = cj.Scene.build(cloth, held=cloth.uv[:, 0] <= 1e-9, solver="sparse", preconditioner="structured")
        x0 = lab.cantilever_start(cloth, fabric, 0.05, 0.0)
        return jax.grad(lambda f: cj.settle(scene, f, x0).positions[:, 2].min())(fabric).bend

    with warnings.catch_warnings():
        warnings.simplefilter("error", cj.GradientWarning)
        converged = gradient(11)
    monkeypatch.setattr(solve, "IMPLICIT_CG_STEPS", 1)
    with pytest.warns(cj.GradientWarning, match=r"stopped after 1 iterations \(its limit\)"):
        approximate = jax.block_until_ready(gradient(12))
    assert np.all(np.isfinite(converged)) and np.all(np.isfinite(approximate))


def test_scene_rejects_unknown_preconditioner():
    with pytest.raises(ValueError, match="preconditioner"):
        cj.Scene.build(cj.mesh.rectangle(0.1, 0.1, 0.05), preconditioner="jacobi")


def test_solves_of_one_mesh_on_two_threads_keep_their_own_factors(cotton):
    """Settles and implicit gradients of one sparse mesh running at once (a fit's drapes on
    several threads) each hold their own factor: the same drapes and gradients as one by one."""
    from concurrent.futures import ThreadPoolExecutor

    cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", 0)
    scene = cj.Scene.build(cloth, held=cloth.uv[:, 0] <= 1e-9, solver="sparse")
    fabrics = [cotton.replace(bend=b) for b in (1e-5, 2e-5, 4e-5, 8e-5)]
    x0 = lab.cantilever_start(cloth, fabrics[0], 0.05, 0.0)
    tip = jax.jit(jax.value_and_grad(lambda f: cj.settle(scene, f, x0).positions[:, 2].min()))
    one_by_one = [tip(f) for f in fabrics]
    with ThreadPoolExecutor(2) as pool:
        at_once = list(pool.map(tip, fabrics * 3))
    for (value, grad), (value_1, grad_1) in zip(at_once, one_by_one * 3):
        assert float(value) == float(value_1)
        np.testing.assert_allclose(grad.bend, grad_1.bend, rtol=1e-9)
    # one factor per solve in flight, not one per step: handed back, the pool stays small
    assert len(scene.layout.pattern.factors) <= 4


def test_a_vmapped_gradient_through_a_sparse_settle_is_each_drape_s_own(cotton):
    """Under vmap the implicit gradient's factorisation and its shifted fallback both run for
    every member (a cond is a select there): the fallback must not take the factor of a
    member that keeps it (it did, 2026-12-21: a stale-factor error)."""
    cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", 14)
    scene = cj.Scene.build(cloth, held=cloth.uv[:, 0] <= 1e-9, solver="sparse", preconditioner="structured")
    x0 = lab.cantilever_start(cloth, cotton, 0.05, 0.0)
    gradient = jax.grad(lambda b: cj.settle(scene, cotton.replace(bend=b), x0).positions[:, 2].min())
    bends = jnp.stack([cotton.bend, 1.1 * cotton.bend])
    np.testing.assert_allclose(jax.vmap(gradient)(bends), np.stack([gradient(b) for b in bends]), rtol=1e-8)


def test_a_replaced_or_released_factor_is_not_solved_with():
    n = 20
    a = random_spd(n)
    layout = SparseLayout.from_pairs(n, np.stack(np.nonzero(a), 1))
    b = jnp.ones(n)
    first = layout.factorise(stored(layout, a))
    second = layout.factorise(stored(layout, 2 * a), replaces=first.token)
    np.testing.assert_allclose(second.solve(b), np.linalg.solve(2 * a, np.ones(n)), rtol=1e-10)
    with pytest.raises(Exception, match="solved with after it was replaced"):
        jax.block_until_ready(first.solve(b))
    # a released factor's slot is the next factorisation's
    assert np.all(layout.release(second.token, b) == b)
    third = layout.factorise(stored(layout, 3 * a))
    assert int(third.token[0]) == int(second.token[0])
