"""Static drapes: the equilibrium of the cloth ODE, with gradients by the implicit function theorem.

The steady state of the dynamics M ẍ = f(x, ẋ) has ẋ = 0 and f(x, 0) = −∇E(x) = 0: it is a
stationary point of the potential energy E. `settle` finds a minimum of E over the free
particles by a damped, inexact Newton method:

- the tangent stiffness (a positive semi-definite approximation of ∇²E) plus μM is
  factorised by banded Cholesky (`clothjax.banded`: O(n b²), no dense Jacobian) or
  CHOLMOD (`clothjax.sparse`), with a narrower bending standing in for the exact one
  where the scene says so (`Scene.bending_preconditioner`);
- that factor preconditions a few CG iterations on the exact Hessian + μM (matrix-free
  Hessian–vector products: the gradient linearised once per step by `jax.linearize`,
  so each product runs only the tangent part), which restores Newton's fast local convergence
  where the tangent stiffness drops compression terms (folding cloth);
- a line search sets the step length (backtracking, or doubling while the energy falls);
  the damping μ, like the mass term M/Δt² of an implicit Euler step, takes short,
  dynamics-like steps from the start shape and shrinks ten-fold after every full step;
- a factor is reused for the next step while steps are full and well predicted;
- with self-collision (`clothjax.SelfCollision`) its candidate pairs are found again
  before every step, and no particle moves more than half their margin in one step.

Explicit time stepping would need 10⁵+ steps to settle a stiff fabric; this takes tens to a
few hundred Newton steps (Cusick folds form on the way).

Gradients of the drape with respect to the fabric and the scene come from the implicit
function theorem at the equilibrium x*: for a loss L(x*), solve H λ = ∂L/∂x with
H = ∇²E(x*) by CG (matrix-free Hessian–vector products of the gradient linearised at x*
by `jax.linearize`), preconditioned by the factor of the exact Hessian at x* (of the
tangent stiffness where the equilibrium is a saddle), then dL/dθ = −λᵀ ∂(∇E)/∂θ. The solver's iterations are never differentiated.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from .compiled import lru_jit
from .hostcall import Callbacks, HostFunction
from .fabric import Fabric
from .scene import Scene


class Equilibrium(eqx.Module):
    """Result of `settle`.

    Attributes:
        positions: (N, 3) particle positions at equilibrium, m.
        steps: number of Newton steps taken.
        residual: largest remaining force on a free particle, N.
        converged: whether the residual met the tolerance.
    """

    positions: Float[Array, "N 3"]
    steps: Int[Array, ""]
    residual: Float[Array, ""]
    converged: Bool[Array, ""]


def _free_energy(q: Float[Array, "n 3"], params: tuple[Scene, Fabric]) -> Float[Array, ""]:
    scene, fabric = params
    return scene.potential_energy(scene.expand(q), fabric)


def _hessian_product(q: Float[Array, "n 3"], params: tuple[Scene, Fabric]) -> Callable:
    """d ↦ ∇²E(q) d over the free particles, linearised once at q (so that each product runs
    only the tangent part). The contact's part comes from its per-particle 3×3 blocks
    (`Contact.hessian`), evaluated once here, not from the linearised distance: on the 1 cm
    skirt (7,234 particles, the mannequin's formula) a linearisation and ten products took
    54 ms against 95 ms."""
    scene, fabric = params
    if scene.contact is None:
        return jax.linearize(lambda y: jax.grad(_free_energy)(y, params), q)[1]
    blocks = scene.contact.hessian(scene.expand(q)[scene.free], scene.area[scene.free])
    apart = eqx.tree_at(lambda s: s.contact, scene, None)
    rest = jax.linearize(lambda y: jax.grad(_free_energy)(y, (apart, fabric)), q)[1]
    return lambda d: rest(d) + jnp.einsum("nij,nj->ni", blocks, d)


def _force_tolerance(scene: Scene, fabric: Fabric, rtol: float) -> Float[Array, ""]:
    """Force below which a free particle counts as balanced, N.

    rtol × the weight of an average particle (or of 1 N/kg without gravity), but no less
    than the round-off floor of the membrane forces, ~ ε · stretch · size of the scene."""
    m = jnp.mean(scene.mass(fabric)[scene.free])
    g = jnp.linalg.norm(scene.gravity)
    extent = jnp.max(jnp.abs(scene.positions)) + jnp.sqrt(jnp.sum(scene.area))
    floor = 1e3 * jnp.finfo(scene.positions.dtype).eps * jnp.max(fabric.stretch) * extent
    return jnp.maximum(rtol * m * jnp.where(g > 0, g, 1.0), floor)


def _pcg(hvp: Callable, precondition: Callable, b: Array, max_steps: int, forcing: float,
         truncated: bool = True) -> tuple[Array, Array, Array]:
    """Preconditioned conjugate gradients for A x = b from x = 0: at most `max_steps`
    iterations, stopping at ‖r‖ ≤ forcing ‖b‖ (2-norms, as the recurrence updates r).

    truncated (Steihaug's, for a Newton step): also stop when a search direction has
    negative curvature. Then the last iterate is returned, or — at the first iteration —
    the preconditioned gradient direction P b, which is downhill and, unlike a Newton step
    of the positive definite model, leads away from saddle points. Not truncated (a linear
    solve, such as the implicit gradient's at a saddle, where A is indefinite): CG goes on
    through negative curvature, which its recurrences allow with a positive definite
    preconditioner, though they no longer guarantee convergence; only a direction of zero
    curvature stops it.

    Returns (x, xᵀAx, iterations): the curvature along x comes with it (a CG iterate from 0
    has xᵀAx = bᵀx), so the caller need not apply A once more. (Not lineax's CG: its test
    is per component, |rᵢ| ≤ rtol |bᵢ|, which a zero component of b, a particle the loss
    does not see, never passes once round-off touches rᵢ: the implicit gradient's solves
    all ran to their limit.)"""
    z = precondition(b)
    zero = jnp.zeros((), b.dtype)
    state = (jnp.zeros_like(b), zero, b, z, z, jnp.vdot(b, z), jnp.asarray(0), jnp.asarray(False))
    target = forcing * jnp.linalg.norm(b)

    def cond(state):
        x, xax, r, z, p, rz, k, stop = state
        return (k < max_steps) & ~stop

    def body(state):
        x, xax, r, z, p, rz, k, _ = state
        ap = hvp(p)
        pap = jnp.vdot(p, ap)
        negative = ~(pap > 0) if truncated else (pap == 0)
        alpha = rz / jnp.where(negative, 1.0, pap)
        # negative curvature: keep x, or take P b if there is no iterate yet
        x = jnp.where(negative, jnp.where(k == 0, p, x), x + alpha * p)
        xax = jnp.where(negative, jnp.where(k == 0, pap, xax), jnp.vdot(b, x))
        r = r - alpha * ap
        z = precondition(r)
        rz_new = jnp.vdot(r, z)
        p = z + (rz_new / jnp.where(rz == 0, 1.0, rz)) * p
        done = negative | (jnp.linalg.norm(r) <= target)
        return x, xax, r, z, p, rz_new, k + 1, done

    x, xax, _, _, _, _, k, _ = lax.while_loop(cond, body, state)
    return x, xax, k


def _line_search(value_and_grad: Callable, path: Callable, e: Array, g: Array, slope: Array, max_growth: int = 4,
                 longest: Array | float = jnp.inf):
    """Step length t along dq: backtrack to Armijo's condition from t = 1, or, when the
    full step is accepted at once, keep doubling it while the energy falls (the tangent
    stiffness overestimates the stiffness of cloth that is about to fold), up to 2^max_growth
    and to no more than t = `longest`. `e`, `g`: the energy and its gradient at t = 0.

    Returns (t, E, ∇E at t). One loop evaluates every trial step with its gradient, so the
    energy and its gradient appear once in the compiled program (each copy costs compile
    time: the solver is compiled per mesh), and the step taken needs no evaluation after."""
    tiny = lambda t: jnp.abs(t * slope) <= 1e-12 * (jnp.abs(e) + 1e-300)
    may_grow = ~tiny(1.0) & (2.0 <= longest)  # below round-off, a longer step is noise

    def cond(c):
        return ~c[-1]

    def body(c):
        t_try, t, e_t, g_t, growing, halvings, doublings, _ = c
        e_try, g_try = value_and_grad(path(t_try))
        # backtracking: t_try = 2^-halvings
        settled = (e_try <= e + 1e-4 * t_try * slope) | tiny(t_try) | (halvings >= 30)
        grow = settled & (halvings == 0) & (e_try < e) & may_grow
        # growing: t_try = 2 t, which `longest` allows
        better = growing & (e_try < e_t)
        take = jnp.where(growing, better, settled)
        t, e_t, g_t = jnp.where(take, t_try, t), jnp.where(take, e_try, e_t), jnp.where(take, g_try, g_t)
        doublings = doublings + better
        more = jnp.where(growing, better & (doublings < max_growth) & (2.0 * t <= longest), grow)
        done = jnp.where(growing, ~more, settled & ~grow)
        t_next = jnp.where(growing | grow, 2.0 * t, 0.5 * t_try)
        return t_next, t, e_t, g_t, growing | grow, halvings + ~(growing | settled), doublings, done

    one = jnp.asarray(1.0, dtype=jnp.result_type(e))
    c = (one, one, e, g, jnp.asarray(False), jnp.asarray(0), jnp.asarray(0), jnp.asarray(False))
    _, t, e_t, g_t, *_ = lax.while_loop(cond, body, c)
    return t, e_t, g_t


def _minimise(scene: Scene, fabric: Fabric, q0: Float[Array, "n 3"], rtol: float, max_steps: int,
              progress: Int[Array, ""] | None, cg_steps: int | None = None, reuse: int = 2,
              max_move: float | None = None):
    """Minimise the potential energy over the free particles.

    Outer iterations factorise the tangent stiffness + μM; inner iterations reuse that
    factor as the preconditioner of a few CG steps on the exact Hessian + μM (a chord /
    inexact Newton method), each followed by a line search, until a step is poor or
    `reuse` steps have been taken. Factorisations dominate the cost; gradients, Hessian–
    vector products and energies are cheap next to them.

    CG takes at most `cg_steps` iterations: 8, or 16 where the factor holds a stand-in for
    the bending (`Scene.bending_preconditioner`). Measured on the skirt sewn at 2 cm,
    16 iterations took 261 Newton steps against 8's 353 (67 s against 76 s; 32: 274
    steps), at 1 cm 414 against 583 (239 s against 284 s); with the exact bending in the
    factor, 16 gained less (308 steps against 331).
    """
    if cg_steps is None:
        cg_steps = 8 if scene.bending_preconditioner is None else 16
    scene = scene.with_contacts(scene.expand(q0))
    if scene.self_collision is not None:
        # no pair outside the candidates found before a step can come into contact in it
        limit = scene.self_collision.max_step
        max_move = limit if max_move is None else min(max_move, limit)
    params = (scene, fabric)
    layout = scene.layout
    mdiag = jnp.repeat(scene.mass(fabric)[scene.free], 3).reshape(q0.shape)
    atol = _force_tolerance(scene, fabric, rtol)
    if max_steps == 0:  # only check q0: a small program (see `settle`)
        residual0 = jnp.max(jnp.abs(jax.grad(_free_energy)(q0, params)))
        return q0, jnp.asarray(0), residual0, residual0 <= atol
    # First steps like implicit-Euler steps of a falling cloth: damping μ ~ g / (spacing/10).
    spacing = jnp.sqrt(jnp.mean(scene.area))
    mu0 = jnp.maximum(jnp.linalg.norm(scene.gravity), 1.0) / (0.1 * spacing)

    def inner(q, e, g, mu, factor, step, fresh):
        precondition = lambda r: factor.solve(r.reshape(-1)).reshape(q.shape)

        def cond(c):
            q, e, g, mu, step, k, good, done, fresh = c
            return good & ~done & (k < reuse) & (step < max_steps)

        def body(c):
            q, e, g, mu, step, k, _, _, fresh = c
            damping = mu
            # the self-collision candidates around q (the energy near q does not depend on them)
            params = (scene.with_contacts(scene.expand(q)), fabric)
            value_and_grad = lambda y: jax.value_and_grad(_free_energy)(y, params)
            # linearised once per step, so CG's products only run the tangent part (the 1 cm
            # skirt: 13 ms a product against 20 ms for a jvp of the gradient, before the
            # contact's part came from its blocks)
            hessian = _hessian_product(q, params)
            hvp = lambda d: hessian(d) + mu * mdiag * d
            dq, dq_curvature, _ = _pcg(hvp, precondition, -g, cg_steps, NEWTON_CG_FORCING)
            finite = jnp.all(jnp.isfinite(dq)) & jnp.isfinite(dq_curvature)
            dq = jnp.where(finite, dq, 0.0)
            if max_move is None:
                capped, longest = jnp.asarray(False), jnp.inf
                overshoot = jnp.asarray(1.0, dq.dtype)
                # the model's curvature along dq without the damping (CG's own)
                curvature = jnp.where(finite, dq_curvature, 0.0) - mu * jnp.vdot(dq, mdiag * dq)
            else:
                # No particle moves farther than max_move in one step (nor tunnels through a
                # body). Each is held back on its own: scaling the whole step by its longest
                # move let one particle that pushes against the body freeze all the others.
                length = jnp.linalg.norm(dq, axis=1, keepdims=True)
                capped = jnp.any(length > max_move)
                overshoot = jnp.max(length) / max_move  # before the cap
                dq = dq * jnp.minimum(1.0, max_move / jnp.maximum(length, 1e-300))
                # the line search's longest step: t · (the farthest move) ≤ max_move
                longest = max_move / jnp.maximum(jnp.max(jnp.linalg.norm(dq, axis=1)), 1e-300)
                curvature = jnp.vdot(dq, hvp(dq) - mu * mdiag * dq)  # of the capped step
            slope = jnp.vdot(g, dq)
            path = lambda t: q + t * dq
            t, e_new, g_new = _line_search(value_and_grad, path, e, g, slope, longest=longest)
            q_new = path(t)
            predicted = -(t * slope + 0.5 * t * t * curvature)
            ratio = (e - e_new) / jnp.where(predicted > 0, predicted, 1.0)
            # Near convergence energy changes may be below round-off: then judge by the force
            # (its 2-norm: an inexact Newton step need not lower every particle's force), or
            # by an energy drop that matches the model's (noise would not). Judging by the
            # largest force alone rejected good steps and crawled: a 2,601-particle sheet
            # took 130 of its 393 steps to go from 4·10⁻⁷ N to the 2·10⁻⁹ N tolerance.
            tiny = jnp.abs(predicted) <= 1e-12 * (jnp.abs(e) + 1e-300)
            better = jnp.linalg.norm(g_new) < jnp.linalg.norm(g)
            measured = (e_new < e) & (jnp.abs(ratio - 1.0) < 0.5)
            accept = (slope < 0) & jnp.isfinite(e_new) & (((e_new < e) & ~tiny) | (tiny & (better | measured)))
            # the start's own energy and gradient (see `state` below)
            accept = accept | fresh
            q = jnp.where(accept, q_new, q)
            e = jnp.where(accept, e_new, e)
            g = jnp.where(accept, g_new, g)
            residual = jnp.max(jnp.abs(g))
            if progress is not None:
                def report():
                    _progress((), progress, step + 1, residual, e, mu, has_side_effect=True)

                lax.cond(fresh, lambda: None, report)
            # Damping (the trust region): relax it fast after full, well-predicted steps
            # (the preconditioner need not change: only the CG operator sees μ), keep it
            # after short steps, raise it after failures.
            # A step held back by max_move raises the damping instead: a small μ lets the
            # nearly free modes (a garment not yet resting on the body) dominate the Newton
            # step, and that step, cut to max_move, moves the cloth rigidly to no purpose.
            # A capped step the line search cut short (each particle's move held back on its
            # own bends the Newton step, and stiff seams and membrane then stop it) raises it
            # by as much as the step overshot max_move, 4- to 100-fold: doubled, as before, a
            # run of such steps each moved the cloth by ~10⁻¹⁰ m (about a tenth of the 1 cm
            # skirt's and dress's Newton steps, 2026-12-25).
            full = accept & (t >= 1.0) & (ratio > 0.5) & ~capped
            mu = jnp.select([full, capped & (t >= 0.25), capped, accept & (t >= 0.25)],
                            [mu / 10.0, 2.0 * mu, jnp.clip(overshoot, 4.0, 100.0) * mu, mu], 4.0 * mu)
            # below 10⁻⁶ μ₀ the damping is negligible; keeping it there lets a failed step
            # bring it back to a useful value in a few increases
            mu = jnp.maximum(mu, 1e-6 * mu0)
            # Keep the factor while the steps are full and well predicted. The start's
            # evaluation is no step: it leaves the damping, the count and the factor's use.
            mu = jnp.where(fresh, damping, mu)
            step, k = jnp.where(fresh, step, step + 1), jnp.where(fresh, k, k + 1)
            return q, e, g, mu, step, k, full | fresh, residual <= atol, jnp.asarray(False)

        c = (q, e, g, mu, step, jnp.asarray(0), jnp.asarray(True), jnp.asarray(False), fresh)
        q, e, g, mu, step, k, good, done, fresh = lax.while_loop(cond, body, c)
        return q, e, g, mu, step, done, fresh

    def cond(state):
        q, e, g, mu, step, done, fresh, _ = state
        return ~done & (step < max_steps) & (mu < 1e30)

    constant = scene.constant_stiffness(fabric)

    def body(state):
        q, e, g, mu, step, _, fresh, previous = state
        x = scene.expand(q)
        stiffness = scene.with_contacts(x).tangent_stiffness(x, fabric, constant)
        # in place of the last step's factor: each solve holds one factor at a time, its own
        factor = layout.factorise(stiffness.at[scene.diagonal_slots].add(mu * mdiag.reshape(-1)), replaces=previous)
        return lax.cond(
            factor.ok,
            lambda: inner(q, e, g, mu, factor, step, fresh),
            lambda: (q, e, g, 4.0 * mu, step + 1, jnp.asarray(False), fresh),
        ) + (factor.token,)

    # The start's energy and gradient are not evaluated here but by the first pass of the
    # inner loop (`fresh`): from a zero gradient its CG step is zero, and its line search,
    # against an infinite energy, takes t = 1, the start, with the energy and gradient
    # there. A second copy of the energy's gradient in the program cost its compile time
    # (the solver is compiled per mesh), where the pass costs a product and two solves.
    state = (q0, jnp.asarray(jnp.inf, q0.dtype), jnp.zeros_like(q0), mu0, jnp.asarray(0), jnp.asarray(False),
             jnp.asarray(True), layout.no_factor())
    q, e, g, mu, step, done, fresh, last = lax.while_loop(cond, body, state)
    q = layout.release(last, q)
    # fresh: no factor of the first step's matrix was ever found, nor the start's force
    return q, step, jnp.where(fresh, jnp.inf, jnp.max(jnp.abs(g))), done


def _minimise_each(params: tuple[Scene, Fabric], q0: Float[Array, "n 3"], rtol: float, max_steps: int,
                   progress: Int[Array, ""] | None, max_move: float | None = None):
    """`_minimise`, solved one problem at a time under `jax.vmap` (in one compiled loop).

    Vectorised, the Newton loop would run every drape until the slowest has converged, take
    both sides of every `lax.cond` and line-search branch, and still factorise each drape's
    matrix on its own: a batch of 8 Cusick drapes took 2.2× as long per fabric as a loop."""
    dynamic, static = eqx.partition((params, q0, progress), eqx.is_array)

    @jax.custom_batching.sequential_vmap
    def run(dynamic):
        (scene, fabric), q, progress = eqx.combine(dynamic, static)
        return _minimise(scene, fabric, q, rtol, max_steps, progress, max_move=max_move)

    return run(dynamic)


@eqx.filter_custom_vjp
def _implicit(params, q_star):
    """Identity on the equilibrium q*, with the implicit-function-theorem gradient."""
    return q_star


@_implicit.def_fwd
def _implicit_fwd(perturbed, params, q_star):
    return q_star, None


@_implicit.def_bwd
def _implicit_bwd(residuals, q_bar, perturbed, params, q_star):
    scene, fabric = params
    scene = scene.with_contacts(scene.expand(q_star))
    params = (scene, fabric)  # the same tree, with the candidates of q*
    grad_q = jax.grad(_free_energy)
    x_star = scene.expand(q_star)
    # Preconditioned by the factor of the exact Hessian, CG converges in a step or two. A
    # saddle (a flat specimen in compression, which by symmetry stays flat) has an
    # indefinite Hessian and no Cholesky factor: then the tangent stiffness's, and where
    # even that fails (a marginally stable equilibrium) a slightly shifted one. Each in a slot
    # of its own: under vmap a cond runs both branches for every member, and a factor that
    # replaced another would take it from the members that keep it.
    exact = scene.layout.factorise(scene.tangent_stiffness(x_star, fabric, exact=True))
    stiffness = scene.tangent_stiffness(x_star, fabric)
    tangent = lax.cond(exact.ok, lambda: exact, lambda: scene.layout.factorise(stiffness))
    shift = 1e-8 * jnp.max(jnp.abs(stiffness))
    factor = lax.cond(
        tangent.ok, lambda: tangent,
        lambda: scene.layout.factorise(stiffness.at[scene.diagonal_slots].add(shift)),
    )
    hessian = _hessian_product(q_star, params)
    precondition = lambda r: factor.solve(r.reshape(-1)).reshape(r.shape)
    lam, _, steps = _pcg(hessian, precondition, q_bar, IMPLICIT_CG_STEPS, IMPLICIT_CG_RTOL, truncated=False)
    for token in (exact.token, tangent.token, factor.token):
        lam = scene.layout.release(token, lam)
    # how far λ is from solving H λ = ∂L/∂q, said on the host (a check inside the program
    # would be a Python callback, which keeps jax from caching it)
    scale = jnp.maximum(jnp.linalg.norm(q_bar), jnp.finfo(q_bar.dtype).tiny)
    relative = jnp.linalg.norm(hessian(lam) - q_bar) / scale
    _gradient_check((), steps < IMPLICIT_CG_STEPS, jnp.all(jnp.isfinite(lam)), relative,
                    jnp.asarray(steps, jnp.int64), jnp.asarray(lam.shape[0], jnp.int64), has_side_effect=True)
    _, vjp = eqx.filter_vjp(lambda p: grad_q(q_star, p), params)
    (cotangent,) = vjp(lam)
    return jax.tree.map(lambda c: None if c is None else -c, cotangent, is_leaf=lambda c: c is None)


NEWTON_CG_FORCING = 0.01
"""A Newton step's CG stops when its residual |(H + μM) dq + ∇E| ≤ this × |∇E|. A tenth was
tried (2026-12-21, one run each, compiled anew): the 1 cm skirt took 282 Newton steps
against 417 and 95 s against 170 s, the dress 223 s against 257 s, the shirt as long, the
sphere's 2 cm sheet 242 steps against 329; but the drape of `benchmarks/mujoco_cusick.py`
148 against 83 (1.6× its time), and the 3 cm skirt's garment fit from the shell (`pytest -m
slow -k garment_fit_command`, fitted from 3× the bend) found 1.77 × the bend instead of
within 5 % (it passes with a hundredth): the looser steps led the fit's settles onto
another fold branch. So a hundredth, until the solves a fit makes are safe from that."""

IMPLICIT_CG_STEPS = 1000
"""CG iterations at most in the implicit gradient's solve H λ = ∂L/∂x (a stable drape takes
one or two; a saddle, preconditioned by the tangent stiffness, a few hundred)."""

IMPLICIT_CG_RTOL = 1e-10
"""The implicit gradient's CG stops when its residual |H λ − ∂L/∂x| ≤ this × |∂L/∂x|."""


GRADIENT_RTOL = 1e-6
"""Relative residual |H λ − ∂L/∂x| / |∂L/∂x| of an implicit gradient's solve that stopped at
its iteration limit above which the gradient is reported as approximate (`GradientWarning`)."""


class GradientWarning(UserWarning):
    """An implicit gradient whose linear solve did not converge: the gradient is approximate."""


def _report_gradient(args, results):
    converged, finite, relative, steps, particles = args
    # Judged only where CG stopped at its limit: CG stops at IMPLICIT_CG_RTOL in its own
    # recurrence, and the recomputed residual of a converged solve can sit at round-off,
    # near 1e-5 of |∂L/∂x| in stiff membranes, without the gradient being approximate
    if not (bool(converged) or float(relative) <= GRADIENT_RTOL) or not bool(finite):
        warnings.warn(f"the implicit gradient's CG solve for {int(particles)} particles stopped after {int(steps)} "
                      f"iterations (its limit) with "
                      f"|H λ - dL/dx| / |dL/dx| = {float(relative):.1e}: the gradient is approximate. The "
                      "equilibrium may be marginally stable (a fold about to snap): check the drape, or settle "
                      "it with a smaller rtol", GradientWarning, stacklevel=1)


_gradient_check = HostFunction("clothjax_implicit_gradient_check", _report_gradient)


def settle(
    scene: Scene,
    fabric: Fabric,
    x0: Float[Array, "N 3"] | None = None,
    *,
    rtol: float = 1e-9,
    max_steps: int = 400,
    throw: bool = True,
    progress: Callable | None = None,
    max_move: float | None = None,
) -> Equilibrium:
    """The static drape: the stable equilibrium of the cloth under gravity, contact and holds.

    Args:
        scene: the placed cloth (held particles stay at `scene.positions`).
        fabric: the fabric parameters. A batch via `jax.vmap` is solved one drape after
            another in one compiled program (each drape takes its own Newton path).
        x0: (N, 3) start shape for the free particles (default `scene.positions`). The
            minimum reached is the one downhill of x0: break symmetries here.
        rtol: stop when every free particle's net force is below rtol × the weight of an
            average particle.
        max_steps: Newton steps at most. 0 takes x0 as the equilibrium and only checks its
            residual: the implicit gradient of a drape settled earlier (e.g. by another
            call), from a program much smaller (quicker to compile) than the solver's.
        throw: raise `SettleError` if the solve did not converge or produced NaN (like
            diffrax's `throw`).
        progress: optional callback(step, residual_N, energy_J, damping) per Newton step.
        max_move: if given, no particle moves more than this (m) in one Newton step: for
            scenes where large forces would carry the cloth through a thin solid in one
            step (seams pulling panels around a body's arms), at the cost of more steps.

    Returns:
        `Equilibrium`; `positions` is differentiable with respect to every floating-point
        leaf of `scene` and `fabric` (implicit function theorem).
    """
    if max_move is not None and not (isinstance(max_move, (int, float)) and 0 < max_move < float("inf")):
        raise ValueError(f"max_move must be a positive length in metres or None, got {max_move!r}")
    token = None if progress is None else _PROGRESS.add(progress)
    traced = False
    try:
        eq = _settle(scene, fabric, x0, rtol=rtol, max_steps=max_steps, max_move=max_move,
                     progress=None if token is None else np.asarray(token, np.int64))
        traced = isinstance(eq.positions, jax.core.Tracer)
        if token is not None and not traced:
            jax.block_until_ready(eq.positions)  # the reports are made by then
    finally:
        if not traced:  # under the caller's trace, the program reports when it runs, later
            _PROGRESS.discard(token)
    if not throw:
        return eq
    if traced:
        # inside the caller's jit, grad or vmap: the check has to be part of the program
        q = eqx.error_if(eq.positions, ~jnp.all(jnp.isfinite(eq.positions)), _DIVERGED)
        q = eqx.error_if(q, ~eq.converged, _NOT_SETTLED)
        return eqx.tree_at(lambda e: e.positions, eq, q)
    # checked here, not in the compiled solver: a check inside would be a Python callback,
    # which keeps jax from caching the program across processes
    if not bool(jnp.all(jnp.isfinite(eq.positions))):
        raise SettleError(_DIVERGED)
    if not bool(jnp.all(eq.converged)):
        raise SettleError(_NOT_SETTLED)
    return eq


def precompile_settle(scene: Scene, fabric: Fabric, x0: Float[Array, "N 3"] | None = None, *, rtol: float = 1e-9,
                      max_steps: int = 400, progress: bool = False, max_move: float | None = None) -> None:
    """Compile the program of `settle(scene, fabric, x0, ...)` without solving: for a thread
    to do while another solve runs (XLA compiles on one core, and a 1 cm garment's solver
    takes it ~13 s). A `settle` of the same shapes and options then starts at once, or waits
    for the compile if it comes first. `progress`: whether that call will pass a callback."""
    _settle.precompile(scene, fabric, x0, rtol=rtol, max_steps=max_steps, max_move=max_move,
                       progress=np.asarray(0, np.int64) if progress else None)


_PROGRESS = Callbacks()
"""The progress callbacks of the solves running now: the compiled solver reports to the one
its token names."""


def _report(args, results):
    token, step, residual, energy, damping = args
    _PROGRESS[token](int(step), float(residual), float(energy), float(damping))


_progress = HostFunction("clothjax_settle_progress", _report)


class SettleError(RuntimeError):
    """`settle` diverged or did not reach equilibrium (the message says which, and what to try)."""


_DIVERGED = ("settle diverged (NaN positions): check that the fabric parameters are finite and in realistic SI "
             "ranges (density kg/m², stretch/shear N/m, bend N·m)")
_NOT_SETTLED = ("settle did not reach equilibrium within max_steps Newton steps: raise max_steps, loosen rtol, or "
                "check that the scene holds the cloth (an unheld cloth can slide away)")


@lru_jit
def _settle(scene: Scene, fabric: Fabric, x0, *, rtol, max_steps, progress, max_move) -> Equilibrium:
    """`settle` without its convergence check (the compiled solver)."""
    x_start = scene.positions if x0 is None else jnp.asarray(x0, dtype=scene.positions.dtype)
    q0 = x_start[scene.free]
    params = (scene, fabric)
    q_star, steps, residual, converged = _minimise_each(
        lax.stop_gradient(params), lax.stop_gradient(q0), rtol, max_steps, progress, max_move
    )
    q = _implicit(params, q_star)
    return Equilibrium(scene.expand(q), steps, residual, converged)
