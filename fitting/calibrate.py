"""Calibrating a fabric: the parameters whose simulated drapes best reproduce measurements.

`fit` fits one measurement, `fit_joint` several of one fabric at once (warp strip + weft
strip + Cusick drape is how labs calibrate a fabric for garment CAD). Both minimise

    L(x) = ½ mean_i r_i(x)²,

the robust residuals (`Term.residuals`, in units of the measurement noise) of every term,
over log-factors x of the free parameters (`Parameters`), with `jax.scipy.optimize.minimize`
(BFGS) and gradients from `jax.grad` through `settle` (implicit function theorem).

Uncertainty: at the optimum the residual Jacobian J (central differences in x, one batch
of drapes) gives the Gauss–Newton covariance (Σ_t J_tᵀ J_t / s_t²)⁻¹, where s_t² is the
residual variance of term t in units of its stated noise, but at least 1 (a measurement is
trusted to its stated noise at best, less if it fits worse); standard errors in SI follow by the delta method
(σ_θ = θ σ_x). Residuals are treated as independent: a Cusick contour is therefore reduced
to a few block means (`terms.QUANTILES`), and its noise includes the spread between
repeats of the test. A Cusick drape is one of many fold patterns the fabric can form: the
covariance adds the scatter of the refits that fresh fold patterns at the optimum would
give (`FOLD_REPEATS` per Cusick term, linearised; see `_fold_covariance`).
A parameter whose relative uncertainty exceeds `UNIDENTIFIABLE` is reported (and warned
about) as not identifiable from the data.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
import warnings
from typing import NamedTuple
from collections.abc import Callable, Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.optimize  # noqa: F401  (not loaded by `import jax`)
import numpy as np
from jaxtyping import Array, Float

from clothjax import Drape, Fabric
from clothjax.compiled import lru_jit
from clothjax.hostcall import Callbacks, HostFunction
from clothjax.drape import atomic_path, fabric_attributes, fabric_from_attributes

from .parameters import AXES, LIMIT, Parameters, check_free
from .threads import default_threads, each
from .terms import Term, make_terms, mesh_chosen, refold

UNIDENTIFIABLE = 0.5
"""Relative standard error above which a parameter is reported as not identifiable."""

RESTARTS = 3
"""BFGS restarts after a failed line search."""

RESTART_RADIUS = float(np.log(2.0))
"""A restart searches within ×/÷ 2 of where it begins. Restarts happen where the line search
failed, i.e. where the loss is rough (a Cusick drape's folds snap between patterns when
continued far from where they formed): an unbounded first step from a fresh Hessian
estimate lands anywhere in the ×/÷ 1000 range, on another fold pattern."""

FOLD_ROUNDS = 3
"""Times a fit with Cusick terms re-forms the folds at the fitted fabric and refits."""

FOLD_MOVE = float(np.log(1.05))
"""A fit that ends further than this (in log-parameters: 5 %) from the fabric its Cusick folds
formed at re-forms them there and refits."""

FOLD_RADIUS = float(np.log(1.3))
"""A refit on folds formed at a fabric searches within ×/÷ 1.3 of it."""

FD_STEP = 1e-3
"""Central-difference step in log-parameters for the uncertainty Jacobian."""

FOLD_REPEATS = 4
"""Fresh fold patterns of each Cusick term simulated at the optimum to measure how much the
fitted parameters depend on where the folds happened to fall (see `_fold_covariance`)."""

_FABRIC_KEYS = tuple(fabric_attributes(Fabric(1.0, 1.0, 1.0, 1.0)))


class IdentifiabilityWarning(UserWarning):
    """A free parameter is (nearly) undetermined by the data."""


class FitInterrupted(Exception):
    """The fit was stopped (SIGINT/SIGTERM); `checkpoint` holds the best point so far, if any."""

    def __init__(self, checkpoint: Path | None):
        self.checkpoint = checkpoint
        where = f"; progress saved in {checkpoint} (continue with resume)" if checkpoint else ""
        super().__init__(f"fit interrupted{where}")


# ------------------------------------------------------------------------------ the problem
class Problem(eqx.Module):
    """The free parameters and the measurement terms: residuals and loss as functions of
    the log-factors x (p,).

    The optimiser sees y with x = center + radius·tanh(scale·y / radius): the first search
    may roam ×/÷ 1000 from the start (radius `LIMIT`), restarts stay within
    `RESTART_RADIUS` of where they begin (`around`). `scale` (p,) makes the loss's
    curvature about one in every y (`variable_scale`): BFGS starts from the identity
    Hessian, and parameters that the data fix to 0.3 % and to 10 % would otherwise take it
    tens of evaluations to tell apart. `threads`: drapes solved at once (`each`)."""

    params: Parameters
    terms: tuple[Term, ...]
    center: Float[Array, " p"]
    radius: Float[Array, ""]
    scale: Float[Array, " p"]
    threads: int = eqx.field(static=True)

    def __init__(self, params: Parameters, terms: tuple[Term, ...], center=None, radius=LIMIT, scale=None,
                 threads: int = 1):
        self.params, self.terms = params, tuple(terms)
        self.center = jnp.zeros(params.size) if center is None else jnp.asarray(center, dtype=float)
        self.radius = jnp.asarray(radius, dtype=float)
        self.scale = jnp.ones(params.size) if scale is None else jnp.asarray(scale, dtype=float)
        self.threads = int(threads)

    def around(self, x, radius: float) -> "Problem":
        """The same problem searched within `radius` (log-factor) of x."""
        return Problem(self.params, self.terms, x, radius, self.scale, self.threads)

    def rescaled(self, scale) -> "Problem":
        """The same problem with the optimiser's variables scaled by `scale` (p,)."""
        return Problem(self.params, self.terms, self.center, self.radius, scale, self.threads)

    def with_threads(self, threads: int) -> "Problem":
        """The same problem solving `threads` drapes at once."""
        return Problem(self.params, self.terms, self.center, self.radius, self.scale, threads)

    @property
    def n_residuals(self) -> int:
        return sum(t.size for t in self.terms)

    @property
    def size(self) -> int:
        return self.params.size

    @property
    def piecewise(self) -> bool:
        """Whether any term's loss jumps between fold patterns (`Term.piecewise`)."""
        return any(t.piecewise for t in self.terms)

    def term_rows(self) -> list[slice]:
        """Where each term's residuals sit in `residuals` (M,)."""
        ends = np.cumsum([t.size for t in self.terms])
        return [slice(int(e - t.size), int(e)) for e, t in zip(ends, self.terms)]

    def drapes(self, x) -> tuple[Drape, ...]:
        fabric = self.params.fabric(x)
        return tuple(each(lambda t: t.drape(fabric), self.terms, self.threads))

    def residuals(self, x, drapes=None):
        """All residuals, concatenated (M,); NaN where a drape did not settle."""
        drapes = self.drapes(x) if drapes is None else drapes
        return jnp.concatenate([t.residuals(d) for t, d in zip(self.terms, drapes)])

    def evaluate(self, x) -> tuple[np.ndarray, float, np.ndarray, tuple]:
        """Residuals (M,), the loss ½ mean r², its gradient in x (p,) and each term's settled
        shape (N_t, 3), at log-factors x (p,).

        A lab scene's drape is settled by `settle`'s own compiled solver, which every drape
        of its mesh shares (strips cut along warp and weft, other Cusick seeds); then the
        residuals and their implicit gradient come from a small compiled function per kind
        of term (`_evaluate_term`), reused by every fit and by the uncertainty, whatever
        its free parameters (it differentiates in all of `AXES`)."""
        x = np.asarray(x, dtype=float)
        fabric = self.params.fabric(jnp.asarray(x))
        embedding, on_axes = self.params.embedding(), self.params.on_axes()

        def one(t: Term):
            drape = t.drape(fabric) if t.in_lab else None
            if drape is not None and not bool(jnp.all(drape.converged)):
                return np.full(t.size, np.nan), np.zeros(self.size), drape.positions
            term, setup = t.shared()
            r_t, g_t, shape = _evaluate_term(on_axes, term, embedding @ x,
                                             None if drape is None else drape.positions, setup)
            return np.asarray(r_t), embedding.T @ np.asarray(g_t), shape

        r, grads, shapes = zip(*each(one, self.terms, self.threads))
        r, shapes = np.concatenate(r), tuple(shapes)
        if not np.all(np.isfinite(r)):
            # a drape that did not settle is a failed step for the line search, not a NaN
            return r, 1e12, np.zeros(self.size), shapes
        return r, float(0.5 * np.mean(r**2)), sum(grads) / r.size, shapes

    def bounded(self, y):
        """x from the optimiser's y."""
        return self.center + self.radius * jnp.tanh(self.scale * y / self.radius)

    def bounded_slope(self, y) -> np.ndarray:
        """dx/dy (p,), elementwise."""
        scale = np.asarray(self.scale)
        return scale * (1.0 - np.tanh(scale * np.asarray(y) / float(self.radius)) ** 2)

    def unbounded(self, x):
        c, r = np.asarray(self.center), float(self.radius)
        return jnp.asarray(r * np.arctanh(np.clip((np.asarray(x) - c) / r, -0.999, 0.999)) / np.asarray(self.scale))


def _residuals_at(params: Parameters, term: Term, x, settled, setup=None) -> tuple[Array, Drape]:
    """One term's residuals (M_t,) at log-factors x (p,) and its drape, from the arguments
    of `_term_evaluation`."""
    drape = term.drape(params.fabric(x), settled, setup)
    if settled is not None:
        # the solve judged convergence; a second test in another program could differ
        # in the last bit of a residual right at the tolerance
        drape = eqx.tree_at(lambda d: d.converged, drape, jnp.asarray(True))
    return term.residuals(drape), drape


def _term_evaluation(params: Parameters, term: Term, x, settled, setup=None):
    """One term at log-factors x (p,): its residuals (M_t,) (NaN where its drape did not
    settle), the gradient of ½ Σ r² in x (p,), and the settled shape (N, 3). `settled`:
    the drape's equilibrium (N, 3), solved and found converged by `Term.drape`, or None to
    solve here. `term`, `setup`: from `Term.shared`."""

    def half_squares(x):
        r, drape = _residuals_at(params, term, x, settled, setup)
        return 0.5 * jnp.sum(jnp.where(jnp.isfinite(r), r, 0.0) ** 2), (r, drape.positions)

    (_, (r, shape)), grad = jax.value_and_grad(half_squares, has_aux=True)(x)
    return r, grad, shape


_evaluate_term = lru_jit(_term_evaluation)


@lru_jit
def _term_residuals(params: Parameters, term: Term, x, settled, setup=None) -> Array:
    """The residuals of `_term_evaluation` without their gradient (M_t,), from the same
    arguments: one compiled program per kind of term and mesh topology, whatever the
    specimen's size and grain (run op by op, a scan's point-to-surface distances on a new
    mesh took ~1 s)."""
    return _residuals_at(params, term, x, settled, setup)[0]


def _residuals_without_gradient(params: Parameters, term: Term, x: np.ndarray) -> tuple[Drape, Array]:
    """A term's drape at log-factors x (p,) of `params` and its residuals (M_t,), by the
    compiled `_term_residuals` that every free set and specimen size of its kind shares."""
    drape = term.drape(params.fabric(jnp.asarray(x)))
    shared, setup = term.shared()
    return drape, _term_residuals(params.on_axes(), shared, params.embedding() @ x, drape.positions, setup)


def _follow(problem: Problem, shapes, chosen: Callable[[Term], bool] | None = None) -> Problem:
    """The problem with the drapes of the `chosen` terms (default: those continuing from a
    start, the Cusick drapes) continuing from `shapes` (each term's settled shape (N_t, 3)
    at a nearby fabric: the same folds). `_uncertainty` chooses the garment terms, which
    otherwise settle from their scans (`garments.garment_drape`'s `start`)."""
    chosen = (lambda t: t.start is not None) if chosen is None else chosen
    terms = tuple(eqx.tree_at(lambda t: t.start, t, np.asarray(s), is_leaf=lambda v: v is None) if chosen(t) else t
                  for t, s in zip(problem.terms, shapes))
    return eqx.tree_at(lambda p: p.terms, problem, terms)


SCALE_STEP = 0.01
"""Step in log-parameters of the finite differences that estimate the variable scaling."""


def variable_scale(problem: Problem, x, stderr=None) -> np.ndarray:
    """Scaling s (p,) of the optimiser's variables, x = s·y near the start, such that the
    loss ½ mean r² has a curvature of about one in every y.

    From `stderr` (the log-factors' standard errors, e.g. an earlier fit's relative
    standard errors; the loss's curvature in x_i is about 1 / (M σ_i²)) if given, else from
    the Gauss–Newton diagonal Σ_r (∂r/∂x_i)² / M by one-sided differences at x (one
    evaluation per parameter, and one at x). At most 1: a
    parameter the data hardly constrain keeps the unscaled variable."""
    M = problem.n_residuals
    if stderr is not None:
        sd = np.asarray(stderr, dtype=float)
        return np.where(np.isfinite(sd) & (sd > 0), np.minimum(sd * np.sqrt(M), 1.0), 1.0)
    x = np.asarray(x, dtype=float)
    r = problem.evaluate(x)[0]
    s = np.ones(problem.size)
    for i in range(problem.size):
        ri = problem.evaluate(x + SCALE_STEP * np.eye(problem.size)[i])[0]
        ok = np.isfinite(ri) & np.isfinite(r)
        curvature = np.sum(((ri - r)[ok] / SCALE_STEP) ** 2) / M
        if curvature > 0:
            s[i] = min(1.0 / np.sqrt(curvature), 1.0)
    return s


_EVALUATORS = Callbacks()
"""The loss evaluators of the optimisations running now: the compiled optimiser calls back
into the one its token names, so it compiles once for every fit."""


def _evaluate_by_token(args, results):
    (token, y), (value, grad) = args, results
    value[...], grad[...] = _EVALUATORS[token](y)


_loss = HostFunction("clothjax_fit_loss", _evaluate_by_token)


@jax.jit
def _minimize_bfgs(y0, token, maxiter, gtol):
    """BFGS on the loss that `_EVALUATORS[token]` computes (value and gradient) on the host.
    Every argument is data: one compiled optimiser per number of free parameters serves
    every fit, whatever its tolerance (which depends on the number of residuals), and it
    is kept between processes (the loss is an FFI target, `clothjax.hostcall`)."""
    shapes = (jax.ShapeDtypeStruct((), y0.dtype), jax.ShapeDtypeStruct(y0.shape, y0.dtype))

    @jax.custom_vjp
    def objective(y):
        return _loss(shapes, token, y)[0]

    def objective_fwd(y):
        return _loss(shapes, token, y)

    def objective_bwd(grad, cotangent):
        return (cotangent * grad,)

    objective.defvjp(objective_fwd, objective_bwd)
    return jax.scipy.optimize.minimize(objective, y0, method="BFGS", options={"maxiter": maxiter, "gtol": gtol})


def _bfgs(problem: Problem, y0, maxiter: int, gtol: float, on_evaluation: Callable, follow_gain: float = 0.0):
    """`jax.scipy.optimize.minimize` (BFGS) with the loss and its gradient computed by
    compiled functions called from the optimiser's loop (a host callback,
    `Problem.evaluate`). Returns the result and the problem as it ended (see below).

    BFGS's line search traces the objective at several call sites; inlining a loss that
    settles drapes at each of them made the compiled optimiser several times larger than
    the loss itself. This way the loss compiles once per kind of term (and is reused by
    every fit) and the optimiser's loop is tiny.

    Cusick drapes continue from the settled shape of the best evaluation so far. Continued
    from a shape far from equilibrium (the folds formed at the start fabric), the Newton
    path crosses fold bifurcations, and which pattern it settles into becomes chaotic in
    the parameters (losses differing ×6 between fabrics 1e-9 apart were seen): the line
    search then fails again and again. From a nearby equilibrium the drape, and the
    loss, change smoothly, and the solves take fewer steps. The shape moves only for a
    gain of more than `follow_gain` in the loss: near the optimum, moving it for round-off
    changes the loss under the line search, which then fails."""
    current = [problem, np.inf]
    # JAX sets the default device inside host callbacks, and jit keys its cache on it: every
    # function called there and again afterwards (the uncertainty, the final drapes) would
    # compile twice, 3–15 s each
    outside = jax.config.jax_default_device

    p = problem.size

    def host(padded):
        y = np.asarray(padded)[:p]
        problem = current[0]
        with jax.default_device(outside):
            _, value, grad, shapes = problem.evaluate(problem.bounded(jnp.asarray(y)))
        on_evaluation(y, value)
        if value < min(current[1] - follow_gain, 1e12):
            current[:] = [_follow(problem, shapes), value]
        return np.asarray(value), _padded(grad * problem.bounded_slope(y))

    token = _EVALUATORS.add(host)
    try:
        res = jax.block_until_ready(_minimize_bfgs(jnp.asarray(_padded(y0)), token, maxiter, gtol))
    finally:
        _EVALUATORS.discard(token)
    res = res._replace(x=res.x[:p], jac=res.jac[:p], hess_inv=res.hess_inv[:p, :p])
    return res, current[0]


class GradientOnlyResult(NamedTuple):
    """The end of `_gradient_only`, with the fields of `jax.scipy.optimize.OptimizeResults`
    that a fit reads (status 0: converged, 1: maxiter, 2: the start did not settle, 3: the
    line search found nothing lower, 4: stopped by a jump up in the loss where its gradient
    still descends), and `jump`: whether it converged at a jump between fold patterns
    (across which the gradient changes sign)."""

    x: np.ndarray
    fun: float
    jac: np.ndarray
    hess_inv: np.ndarray
    status: int
    nit: int
    nfev: int
    jump: bool


SLOPE_TOLERANCE = 0.9
"""A gradient-only line search accepts a step where the directional derivative has fallen to
this fraction of its size at the start (Wolfe's curvature condition, as BFGS's own)."""

JUMP_ALLOWANCE = 0.05
"""How far (relative) the loss may rise along a gradient-only line search: jumps between a
garment's fold patterns were measured at up to 1.3 % of the loss (0.5425 to 0.5494 on the
2 cm skirt's point cloud); a search that sees more has gone past the minimum."""

LINE_SEARCH_EVALUATIONS = 12
"""Evaluations at most in one gradient-only line search."""


def _gradient_only(problem: Problem, y0, maxiter: int, gtol: float, xtol: float, on_evaluation: Callable):
    """Quasi-Newton (BFGS) minimisation of a loss with jumps, on its gradient alone.

    A sewn garment's loss is a patchwork: the drape settled from the scan comes to rest in
    one of several fold patterns, which one changing with the fabric at points a few % of
    bend apart, and the loss jumps there by ~1 % (0.005–0.015 on the 2 cm skirt's point
    cloud) while its gradient hardly changes (measured across patterns at one bend: 0.023
    and 0.050, then 0.17 and 0.18, in ½ mean r² per unit log-bend). BFGS's line search
    compares loss values: it settles on the lowest patch's edge, whatever the gradient says
    there, and fails there again and again (the skirt's fit: 4 % off after 13 evaluations,
    then 90 more at the same edge without ending). Here (after Wilke, Kok, Snyman and
    Groenwold, "Gradient-only approaches to avoid spurious local minima in unconstrained
    optimization", Optim. Eng. 14, 2013) the line search looks only for where the
    directional derivative changes sign (it expands the step while it is negative and
    brackets it by regula falsi and bisection), so the fit ends where the gradient vanishes
    or changes sign: at a jump of the gradient itself, when the bracket round that sign
    change along the search direction is narrower than `xtol` and the gradient's component
    along the jump (normal to the gradient's change across it) is below `gtol` (`jump`).
    Values are not ignored altogether: a trial where the loss has risen by more than
    `JUMP_ALLOWANCE` over the lowest of its search bounds the search as a positive slope
    would (the 3 cm skirt's first search, doubling its step while the slope stayed
    negative, went from 1.65× to 0.033× the bend, where the loss had risen from 0.71 to 1.48
    but was flat, and ended there). A bracket that such a rise alone pins to `xtol`, the
    slope negative on both sides, is a failure (status 4), not a minimum.

    Variables y are the problem's (`Problem.bounded`); gtol, xtol in them. Returns a
    `GradientOnlyResult`."""
    p = problem.size
    nfev = 0

    def evaluate(y):
        nonlocal nfev
        nfev += 1
        _, value, grad, _ = problem.evaluate(problem.bounded(jnp.asarray(y)))
        on_evaluation(y, value)
        if not value < 1e12:
            return None, None
        return value, np.asarray(grad) * problem.bounded_slope(y)

    y = np.asarray(y0, dtype=float)
    f, g = evaluate(y)
    H = np.eye(p)
    if f is None:
        return GradientOnlyResult(y, np.inf, np.zeros(p), H, 2, 0, nfev, False)
    status, jump, nit = 1, False, 0
    while nit < maxiter:
        if np.max(np.abs(g)) <= gtol:
            status = 0
            break
        nit += 1
        d = -H @ g
        if g @ d >= 0:  # not a descent direction: the estimate is spoilt, start it afresh
            H, d = np.eye(p), -g
        slope0 = float(g @ d)
        lo, hi = (0.0, f, g, slope0), None  # (step, loss, gradient, directional derivative)
        step, accepted, bracketed, width, lowest = 1.0, None, False, np.inf, f

        def above(value):  # risen past the jumps between patches, over the search's lowest
            return value > lowest + JUMP_ALLOWANCE * abs(lowest)

        for _ in range(LINE_SEARCH_EVALUATIONS):
            f_a, g_a = evaluate(y + step * d)
            if f_a is None:  # did not settle: a failed trial, come back towards lo
                hi_step = step if hi is None else min(step, hi[0])
                step = lo[0] + 0.5 * (hi_step - lo[0])
                continue
            trial = (step, f_a, g_a, float(g_a @ d))
            # far past a minimum the loss can flatten out again (a garment far too soft):
            # a gradient-only search would settle there, so a loss risen by more than
            # patches jump bounds the search like a positive slope
            risen = above(f_a)
            if not risen and abs(trial[3]) <= SLOPE_TOLERANCE * abs(slope0):
                accepted = trial
                break
            if trial[3] < 0 and not risen:
                lo = trial
            else:
                hi, hi_risen = trial, risen
            lowest = min(lowest, f_a)
            if hi is None:
                step *= 2.0
                continue
            span = hi[0] - lo[0]
            if span * np.linalg.norm(d) <= xtol:
                bracketed = True
                break
            # regula falsi on the directional derivative, bisection when it stalls or when
            # the loss, not the slope, bounds the bracket
            t = lo[3] / (lo[3] - hi[3]) if hi[3] > 0 and not hi_risen else 0.5
            step = lo[0] + span * (float(np.clip(t, 0.1, 0.9)) if span < 0.5 * width else 0.5)
            width = span
        # the bracket's far side has the slope still descending only where the loss rose
        # there: a jump up that the gradient says to cross (status 4)
        jumped_up = hi is not None and hi[3] <= 0
        if accepted is None:
            # the sign change is bracketed to xtol (or the search ran out): take the side
            # with the smaller directional derivative, which is not the start, and not one
            # where the loss rose
            candidates = [c for c in (lo, hi) if c is not None and c[0] > 0 and not above(c[1])]
            if not candidates:
                # nothing settled along d, or only higher up: the jump of status 4 (below)
                # met at the start, or nothing lower
                status = 4 if jumped_up else 3
                break
            accepted = min(candidates, key=lambda c: abs(c[3]))
        s = accepted[0] * d
        g_new = accepted[2]
        curvature = float(s @ (g_new - g))
        if curvature > 0:
            rho = 1.0 / curvature
            V = np.eye(p) - rho * np.outer(s, g_new - g)
            H = V @ H @ V.T + rho * np.outer(s, s)
        y, f, g = y + s, accepted[1], g_new
        if bracketed and jumped_up:
            # pinned to xtol by the loss's rise alone, the slope still negative beyond: a
            # jump up to a much worse fold pattern that the gradient says to cross, not a
            # minimum (the 5 cm skirt's cloud, at its 3x start: the loss from 3.07 to 4.95
            # 0.1 % of bend away, the gradient leading away from the true bend)
            status = 4
            break
        if bracketed:
            # the sign change is pinned to xtol along d: the end, if the gradient is all
            # across the jump (along its own change there; always so with one parameter)
            n = hi[2] - lo[2]
            along = g - (g @ n) / max(n @ n, 1e-300) * n
            if np.max(np.abs(along)) <= gtol:
                status, jump = 0, True
                break
    return GradientOnlyResult(y, float(f), g, H, status, nit, nfev, jump)


def _padded(v) -> np.ndarray:
    """v (p,) padded with zeros to `len(AXES)`, the most parameters a fit can free: the
    optimiser runs on that many variables whatever the fit, with a zero gradient (hence
    zero steps, and its own trajectory in the others) in the padding, so one compiled
    optimiser serves every fit (one per size took ~1.5 s each on a cold cache)."""
    v = np.asarray(v, dtype=float)
    return np.concatenate([v, np.zeros(len(AXES) - v.shape[0])])


# ------------------------------------------------------------------------------ bookkeeping
class _Recorder:
    """Keeps the history of evaluations, reports progress, writes the checkpoint."""

    def __init__(self, problem: Problem, progress, checkpoint, should_stop, history):
        self.problem, self.progress, self.checkpoint, self.should_stop = problem, progress, checkpoint, should_stop
        self.history = list(history)
        self.best = min(self.history, key=lambda h: h["loss"]) if self.history else None
        self.run_best = (np.inf, None)  # (loss, log-factors x) of the best evaluation of this run

    def __call__(self, y, value):
        if self.should_stop is not None and self.should_stop():
            raise FitInterrupted(self.checkpoint)  # unwinds the optimiser's loop (as an FFI error)
        x = np.asarray(self.problem.bounded(jnp.asarray(y)))
        fabric = self.problem.params.fabric(jnp.asarray(x))
        record = {"eval": len(self.history) + 1, "loss": value, **fabric_attributes(fabric)}
        self.history.append(record)
        if np.isfinite(value) and value < 1e12:
            if self.best is None or value < self.best["loss"]:
                self.best = record
            if value < self.run_best[0]:
                self.run_best = (value, x)
        if self.checkpoint is not None and self.best is not None:
            _write_checkpoint(self.checkpoint, self.problem.params.names, self.history, self.best)
        if self.progress is not None:
            self.progress(record)


def _write_checkpoint(path: Path, names, history, best):
    import h5py

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["free"] = ",".join(names)
        for k in _FABRIC_KEYS:
            f.attrs[f"fabric/{k}"] = best[k]
        f.create_dataset("history/loss", data=np.array([h["loss"] for h in history]))
        for k in _FABRIC_KEYS:
            f.create_dataset(f"history/{k}", data=np.array([h[k] for h in history]))


def read_checkpoint(path: str | os.PathLike) -> tuple[tuple[str, ...], Fabric, list[dict]]:
    """The free names, best fabric so far and history of a fit checkpoint."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            free = tuple(str(f.attrs["free"]).split(","))
            loss = f["history/loss"][...]
            columns = {k: f[f"history/{k}"][...] for k in _FABRIC_KEYS}
            fabric = fabric_from_attributes(dict(f.attrs))
    except (OSError, KeyError) as e:
        raise ValueError(f"{path} is not a fit checkpoint ({e})") from None
    history = [{"eval": i + 1, "loss": float(loss[i]), **{k: float(v[i]) for k, v in columns.items()}}
               for i in range(len(loss))]
    return free, fabric, history


# ------------------------------------------------------------------------------ the result
@dataclasses.dataclass
class FitResult:
    """The outcome of a fit.

    Attributes:
        fabric: the fitted fabric (SI).
        free: the free parameter names.
        values: fitted value of each free parameter, SI (a (warp, weft) pair for a common
            `stretch` / `bend` factor).
        stderr: standard error of each free parameter, SI, same shapes as `values`
            (Gauss–Newton at the optimum, scaled by the residual variance; it includes
            `discretisation`).
        discretisation: estimated error of each value due to the mesh, SI (value on this
            mesh minus the limit of fine meshes, from one re-simulation at half the element
            size; 0 where no term can be refined, NaN without an uncertainty).
        correlation: (P, P) correlation matrix of the free parameters, in `free` order.
        identifiable: per free parameter, whether its relative standard error is below
            `UNIDENTIFIABLE`.
        loss: ½ mean squared robust residual at the optimum (≈ ½ if the model fits to the noise).
        rms: root-mean-square residual per term, in the term's unit (`Term.unit`: m for
            shapes, N for forces, degrees for shear angles).
        history: one record per loss evaluation: eval, loss, and the fabric's SI attributes.
        n_evals: drapes simulated (optimiser evaluations + the uncertainty Jacobian).
        seconds: wall-clock time.
        converged: whether the optimiser met its tolerance (and every final drape settled).
        message: how the optimisation ended.
        drapes: the fitted drape of each term.
        targets: each term's measurement as compared: points, m, or the shadow summary
            (`terms.shadow_quantiles`), m.
        terms: the measurement terms (with the fold pattern the fit ended on).
    """

    fabric: Fabric
    free: tuple[str, ...]
    values: dict
    stderr: dict
    discretisation: dict
    correlation: np.ndarray
    identifiable: dict
    loss: float
    rms: list
    history: list
    n_evals: int
    seconds: float
    converged: bool
    message: str
    drapes: tuple
    targets: tuple
    terms: tuple

    def relative_stderr(self) -> dict:
        return {k: np.asarray(self.stderr[k]) / np.abs(np.asarray(self.values[k])) for k in self.free}

    def summary(self) -> str:
        """The fitted parameters with ± one standard error, SI and lab units."""
        from .report import summary

        return summary(self)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the fit to HDF5: fitted fabric and uncertainties (attributes), correlation,
        history, and per term the target and the fitted drape. Written atomically."""
        from .report import save_h5

        return save_h5(self, Path(path))

    def report(self, path: str | os.PathLike) -> Path:
        """A PNG report: target vs fit overlay, residual map, loss curve. Written atomically."""
        from .report import report_png

        return report_png(self, Path(path))


# ------------------------------------------------------------------------------ fitting
def _start_points(x0: np.ndarray, p: int, starts: int, seed: int = 0) -> list[np.ndarray]:
    """The given start, then starts − 1 points spread ×/÷ e around it in the free parameters."""
    rng = np.random.default_rng(seed)
    out = [x0]
    for _ in range(starts - 1):
        x = x0.copy()
        x[:p] += rng.uniform(-1.0, 1.0, size=p)
        out.append(x)
    return out


def _predicted_decrease(res) -> float:
    """The loss decrease a quasi-Newton step would still bring, ½ gᵀ H⁻¹ g."""
    g = np.asarray(res.jac)
    return float(0.5 * g @ np.asarray(res.hess_inv) @ g)


def _uncertainty(problem: Problem, x: np.ndarray, r: np.ndarray, fold_repeats: int = FOLD_REPEATS,
                 discretisation: bool = True, shapes=None):
    """Covariance of x: Gauss–Newton from central differences of the residuals, each term
    weighted by its own residual variance (a measurement that fits worse than its stated
    noise counts for less), plus the scatter that other fold patterns of the Cusick terms
    would cause (`_fold_covariance`), plus the square of the estimated discretisation error
    (`_discretisation_error`, a systematic error taken as one standard deviation). Returns
    (cov, stderr of x, discretisation error of x, drapes simulated).

    `shapes`: each term's settled shape at x, which garment drapes continue from for the
    differences (`_follow`; solved here if not given): settled from the scan, one
    side of a difference could land on another fold pattern, and its jump in the
    residuals would pass for a steep response and shrink the standard error."""
    P = problem.size
    steps = np.eye(P) * FD_STEP
    xs = np.concatenate([x + steps, x - steps])
    local = problem
    if problem.piecewise:
        shapes = [d.positions for d in problem.drapes(jnp.asarray(x))] if shapes is None else shapes
        local = _follow(problem, shapes, chosen=lambda t: t.piecewise)
    # by the fit's own compiled functions, `problem.threads` points at once, each point's
    # terms one after another (a vmapped batch would be a new compile, and no faster: the
    # factorisations run one after the other)
    evaluations = each(local.with_threads(1).evaluate, xs, problem.threads)
    rs = np.stack([e[0] for e in evaluations])
    J = (rs[:P] - rs[P:]).T / (2 * FD_STEP)  # (M, P)
    # the Hessian of ½ Σ r² from differences of its exact gradient: smooth even where the
    # unsigned point-to-surface distances are near zero, unlike the Gauss–Newton JᵀJ
    gs = np.stack([e[2] for e in evaluations]) * r.size
    hessian = (gs[:P] - gs[P:]).T / (2 * FD_STEP)
    hessian = 0.5 * (hessian + hessian.T)
    # residuals are in units of the stated noise: a term is trusted to its stated noise at
    # best (which, for a Cusick shadow, includes the spread between repeats of the test),
    # less if it fits worse
    def term_weight(rt):
        m = len(rt)
        return np.full(m, 1.0 / np.sqrt(max(np.sum(rt**2) / max(m * (1 - P / r.size), 1.0), 1.0)))

    weight = np.concatenate([term_weight(r[rows]) for rows in problem.term_rows()])
    J = J * weight[:, None]
    # columns scaled to unit norm, so that the conditioning test compares like with like;
    # directions the data do not constrain get infinite variance (a pseudo-inverse would
    # give them zero, i.e. claim perfect knowledge)
    norms = np.linalg.norm(J, axis=0)
    dead = norms <= 1e-9 * max(norms.max(), 1e-300)
    Js = J / np.where(dead, 1.0, norms)
    w, V = np.linalg.eigh(Js.T @ Js)
    null = w <= 1e-10 * max(w.max(), 1e-300)
    cov_s = (V[:, ~null] / w[~null]) @ V[:, ~null].T
    scale = np.where(dead, 0.0, 1.0 / np.where(dead, 1.0, norms))
    cov = cov_s * np.outer(scale, scale)  # (JᵀJ)⁻¹ on the constrained directions
    cov_fold, n_fold = _fold_covariance(problem, x, r, J, weight, cov, fold_repeats)
    error, n_fine = _discretisation_error(problem, x, hessian, rs) if discretisation else (np.zeros(P), 0)
    cov = cov + cov_fold + np.outer(np.nan_to_num(error), np.nan_to_num(error))
    unconstrained = dead | np.any(null[None, :] & (V**2 > 1e-12), axis=1)
    sd = np.where(unconstrained, np.inf, np.sqrt(np.clip(np.diag(cov), 0, None)))
    cov = np.where(unconstrained[:, None] | unconstrained[None, :], np.inf, cov)
    return cov, sd, np.where(unconstrained, np.nan, error), 2 * P + n_fold + n_fine


DISCRETISATION_TOLERANCE = 0.01
"""Largest estimated discretisation error of a fitted value (relative) that `fit_joint`
accepts without refining the meshes of its refinable terms and fitting again."""

MAX_REFINEMENTS = 2
"""How many times `fit_joint` refines a mesh whose discretisation error is too large."""

DISCRETISATION_ORDER = 2
"""Convergence order of the lab meshes in their element size (measured: the cantilever's
chord angle error falls 3.7× per halving)."""


def _discretisation_error(problem: Problem, x: np.ndarray, hessian: np.ndarray,
                          rs: np.ndarray) -> tuple[np.ndarray, int]:
    """Estimated error of the fitted log-factors x (p,) due to the mesh, and the drapes it took.

    Every term that can be refined (`Term.refined`: the cantilever) is simulated again on a
    mesh of half the element size. The Newton step that the change in the loss gradient
    would cause, δx = −H⁻¹ Δ∇(½ Σ r²) with H the loss's Hessian (`hessian`, (p, p)), is the
    refit the finer mesh would give (gradients, not residual differences: point-to-surface
    distances are unsigned, and their changes are far from linear where a scan fits well).
    Both gradients are central differences with the uncertainty's step (`FD_STEP`): on this
    mesh from its residuals `rs` ((2p, M): at x + FD_STEP eᵢ, then at x − FD_STEP eᵢ), on
    the finer one from two drapes per parameter the term responds to, so that their
    truncation errors cancel and the finer mesh needs only its solver compiled, not its
    gradient (a compile of seconds for each new mesh). With error ∝ hᵏ
    (`DISCRETISATION_ORDER`), the fit on this mesh is off by −δx / (1 − 2⁻ᵏ) (this minus
    the limit of fine meshes); NaN in directions H does not constrain."""
    P = problem.size
    change, n = np.zeros(P), 0
    half_squares = lambda r: 0.5 * np.sum(np.where(np.isfinite(r), r, 0.0) ** 2)
    for term, rows in zip(problem.terms, problem.term_rows()):
        fine = term.refined()
        if fine is None:
            continue
        plus, minus = rs[:P, rows], rs[P:, rows]
        sensitivity = np.linalg.norm(plus - minus, axis=1)
        # a parameter the term hardly responds to (a strip's stretch) moves its gradient by
        # as little on the finer mesh
        responds = sensitivity > 1e-3 * max(sensitivity.max(initial=0.0), 1e-300)
        term_change = np.zeros(P)
        for i in np.flatnonzero(responds):
            halves = []
            for sign in (1.0, -1.0):
                drape, r = _residuals_without_gradient(problem.params, fine, x + sign * FD_STEP * np.eye(P)[i])
                n += 1
                if not bool(jnp.all(drape.converged)):
                    break
                halves.append(half_squares(np.asarray(r)))
            if len(halves) < 2:
                warnings.warn(f"the refined {term.scene} drape did not settle: its discretisation error is not "
                              "estimated", stacklevel=4)
                break
            coarse = (half_squares(plus[i]) - half_squares(minus[i])) / (2 * FD_STEP)
            term_change[i] = (halves[0] - halves[1]) / (2 * FD_STEP) - coarse
        else:
            change += term_change
    if n == 0:
        return np.zeros(P), 0
    w, V = np.linalg.eigh(hessian)
    ok = w > 1e-10 * max(w.max(initial=0.0), 1e-300)
    step = -(V[:, ok] / w[ok]) @ (V[:, ok].T @ change)
    loose = np.any(~ok[None, :] & (V**2 > 1e-12), axis=1)
    return np.where(loose, np.nan, -step / (1.0 - 2.0**-DISCRETISATION_ORDER)), n


def _fold_covariance(problem: Problem, x: np.ndarray, r: np.ndarray, J: np.ndarray, weight: np.ndarray,
                     cov: np.ndarray, repeats: int) -> tuple[np.ndarray, int]:
    """Covariance of x due to where a Cusick specimen's folds fell (or a garment's came to
    rest), and the drapes it took.

    The measured drape is one of many fold patterns the fabric can form, and the fitted
    parameters are those that make the simulated pattern match it. Each Cusick term is
    re-simulated at the optimum from `repeats` fresh start ripples (other seeds), each
    garment term from its scan with fresh noise (`Term.repeat`); the
    Gauss–Newton step each changed residual vector would cause, δx_k = −(JᵀJ)⁻¹ Jᵀ Δr_k,
    is the refit that pattern would give. Their sample covariance (the fitted pattern
    counting as one more sample, δx = 0) is added to the measurement covariance. The
    shadow noise already includes the spread between repeats, but as if it were
    independent between quantiles; a change in the number of folds moves them all
    together, which only this term captures."""
    P = problem.size
    out, n = np.zeros((P, P)), 0
    if repeats < 1:
        return out, 0
    fabric = problem.params.fabric(jnp.asarray(x))
    for term, rows in zip(problem.terms, problem.term_rows()):
        if not term.repeatable:
            continue
        steps = [np.zeros(P)]
        repeated = each(lambda k: term.repeat(fabric, k), range(1, repeats + 1), problem.threads)
        for drape in repeated:
            n += 1
            rk = np.asarray(term.residuals(drape))
            if not np.all(np.isfinite(rk)):
                continue  # a pattern that did not settle says nothing about this one
            dr = np.zeros_like(r)
            dr[rows] = (rk - r[rows]) * weight[rows]
            steps.append(-cov @ (J.T @ dr))
        if len(steps) > 1:
            out += np.cov(np.stack(steps), rowvar=False, ddof=1).reshape(P, P)
    return out, n


class CompileAhead:
    """Programs a fit will need later, compiled in a thread while it (or an earlier fit)
    runs. XLA compiles on about 1.4 of this machine's 2 cores and tracing and the fit's own
    solves on one, so the thread mostly uses time that would be idle (a cold first
    cantilever fit: ~2 s sooner). The work runs the real functions once and drops their
    results; a program the fit needs while it is still compiling here is waited for, not
    compiled twice (`clothjax.compiled.LRUJit`), and an error is left for the real call to
    meet with its own message. `wait` before the programs are needed, and before the
    process may end (the thread is no daemon: a process that ends while XLA compiles in
    it waits for it)."""

    def __init__(self, work: Callable[[], None]):
        self._thread = threading.Thread(target=self._run, args=(work,), name="clothjax-compile-ahead")
        self._thread.start()

    @staticmethod
    def _run(work):
        try:
            work()
        except Exception:  # noqa: BLE001 (only a warm-up)
            pass

    def wait(self) -> None:
        self._thread.join()

    @classmethod
    def for_fit(cls, problem: Problem, refined: bool) -> "CompileAhead":
        """The optimiser (`_minimize_bfgs`, needed once the variables are scaled), then, if
        `refined`, the programs of the finer meshes of the discretisation estimate
        (`Term.refined`: a new mesh topology, whose solver, start shape and residuals
        compile for several seconds)."""
        params = problem.params
        fine = [f for f in (t.refined() for t in problem.terms) if f is not None] if refined else []

        def work():
            padded = np.zeros(len(AXES))
            # the optimiser compiled by running it for no iterations on a stand-in loss, with
            # the argument types of `_bfgs`'s call (the same entry of jit's cache)
            token = _EVALUATORS.add(lambda y: (np.asarray(0.0), padded))
            try:
                jax.block_until_ready(_minimize_bfgs(jnp.asarray(padded), token, 0, 1.0))
            finally:
                _EVALUATORS.discard(token)
            for term in fine:
                jax.block_until_ready(_residuals_without_gradient(params, term, np.zeros(params.size)))

        return cls(work)

    @classmethod
    def for_measurements(cls, measurements: Sequence[tuple], fabric: Fabric, noise: float = 5e-4,
                         should_stop: Callable[[], bool] | None = None) -> "CompileAhead":
        """The solvers and loss programs a later fit of `measurements` will need
        (`examples.fit_five`: the strips' and the Cusick test's while it fits the
        membrane): their terms made at `fabric` and evaluated once (the programs are the
        same for every fabric, see `Problem.evaluate`). Once `should_stop()` is true,
        nothing more is started."""
        measurements, stop = list(measurements), should_stop or (lambda: False)

        def work():
            params = Parameters(("bend",), fabric)
            for scene, target, kwargs in measurements:
                if stop():
                    return
                try:
                    # without the repeats that measure a Cusick test's spread: the same programs
                    terms = make_terms(scene, target, kwargs, fabric, noise, fold_seeds=0)
                    Problem(params, terms).evaluate(np.zeros(params.size))
                except Exception:  # noqa: BLE001 (the others may still compile)
                    pass

        return cls(work)


def fit_joint(
    measurements: Sequence[tuple],
    *,
    fabric: Fabric,
    free: Sequence[str] | str = ("bend",),
    noise: float = 5e-4,
    starts: int = 1,
    maxiter: int = 40,
    gtol: float | None = None,
    progress: Callable[[dict], None] | None = None,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    should_stop: Callable[[], bool] | None = None,
    uncertainty: bool = True,
    fold_repeats: int = FOLD_REPEATS,
    scale: dict | None = None,
    discretisation: bool = True,
    threads: int | None = None,
) -> FitResult:
    """Fit one fabric to several measurements at once.

    Args:
        measurements: (scene, target, kwargs) triples, e.g.
            `[("cantilever", warp_scan, {"direction": "warp"}),
              ("cantilever", weft_scan, {"direction": "weft"}),
              ("cusick", shadow_radii, {})]`; kwargs go to the scene, except `noise` (m,
            this term's measurement noise), `pixel_size` and `center` (for shadow images).
        fabric: start values; parameters not in `free` stay fixed.
        free: names from `fitting.FREE` (or a comma-separated string).
        noise: measurement noise σ, m (default 0.5 mm, a good 3D scan). It sets the scale
            of the robust loss (points farther than 3σ count less); the reported
            uncertainties use each term's residual variance, but never less than this.
        starts: optimisations from this many start points (the given one and random
            ×/÷ e perturbations); the best is kept.
        maxiter, gtol: BFGS iterations and gradient tolerance (on the loss in the scaled
            variables, where its curvature is about one). Default gtol: statistically
            negligible, a quasi-Newton step would lower χ² = Σ r² by less than 0.01.
        progress: called with a record (eval, loss, fabric attributes) after each evaluation.
        checkpoint: HDF5 path where the best point so far and the history are kept
            (atomically rewritten after each evaluation); `resume=True` continues from it.
        should_stop: polled at each evaluation; when it returns True the fit stops with
            `FitInterrupted` (the checkpoint stays complete).
        uncertainty: compute standard errors (2P more drapes); without, stderr is NaN
            (e.g. for a preliminary fit whose result only starts another).
        fold_repeats: fresh fold patterns per Cusick term simulated at the optimum; their
            effect on the fit is part of the stderr (0: leave it out, which understates
            the uncertainty of a fit that relies on a Cusick drape).
        discretisation: estimate the error the mesh causes (two more drapes per cantilever
            term, one at half the element size; `_discretisation_error`) and include it in
            the standard errors; where it exceeds `DISCRETISATION_TOLERANCE`, regrade the
            strips for the fitted fabric's bending length (same elements), or where they
            are graded already give them twice the elements (`Term.refined`), and fit
            again from there, up to `MAX_REFINEMENTS` times. A mesh given by
            `resolution`, `elements` or `grading` is kept.
        scale: expected relative standard errors of free parameters by name (e.g. the
            `relative_stderr()` of earlier fits of the same fabric): they scale the
            optimiser's variables (`variable_scale`). Parameters not named are scaled by
            one-sided differences at the start (one evaluation of every term each).
        threads: drapes solved at once (the terms of an evaluation, the uncertainty's
            points, the repeats of a Cusick test); default the cores this process may use
            (`default_threads`). The result does not depend on it.
    """
    t0 = time.perf_counter()
    free = check_free(free)
    if not isinstance(fabric, Fabric):
        raise ValueError(f"fabric must be a clothjax.Fabric, got {type(fabric).__name__}")
    if not isinstance(starts, int) or starts < 1:
        raise ValueError(f"starts must be a positive integer, got {starts!r}")
    threads = default_threads() if threads is None else threads
    if not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a positive integer, got {threads!r}")
    checkpoint = None if checkpoint is None else Path(checkpoint)
    history = []
    if resume:
        if checkpoint is None:
            raise ValueError("resume needs a checkpoint path")
        if checkpoint.exists():
            saved_free, fabric, history = read_checkpoint(checkpoint)
            if saved_free != free:
                raise ValueError(f"checkpoint {checkpoint} fits {','.join(saved_free)}, not {','.join(free)}")
    if not measurements:
        raise ValueError("nothing to fit: no measurements given")
    params = Parameters(free, fabric)
    terms, mesh_given = [], []
    for m in measurements:
        if not (isinstance(m, (tuple, list)) and len(m) in (2, 3)):
            raise ValueError("each measurement must be a (scene, target, kwargs) triple")
        scene, target, kwargs = (*m, {}) if len(m) == 2 else m
        made = make_terms(scene, target, kwargs, fabric, noise, threads)
        terms.extend(made)
        # a mesh the user chose is kept (its discretisation error is still estimated)
        mesh_given.extend([mesh_chosen(kwargs)] * len(made))
    if any(t.scene == "garment" for t in terms):
        # One garment's solve keeps both cores busy by itself: two at once are no faster (the
        # 2 cm skirt's fit took 106 s on one thread, 124 s on two, the same result to every
        # digit; 2026-12-21, run after run on a machine whose speed varies by tens of %).
        threads = 1
    problem = Problem(params, tuple(terms), threads=threads)
    x0 = np.zeros(params.size)
    _warn_single_strip(problem)
    ahead = CompileAhead.for_fit(problem, refined=discretisation and uncertainty)
    known = {} if scale is None else dict(scale)
    for name in known:
        if name not in free:
            raise ValueError(f"scale names {name!r}, which is not a free parameter")
    sd = np.array([float(np.max(np.atleast_1d(known[n]))) if n in known else np.nan for n in free])

    def scaled_at(problem: Problem, x) -> tuple[Problem, int]:
        """The problem with its variables scaled for x: by the known standard errors, the
        rest by finite differences at x (`variable_scale`); and the evaluations that took."""
        s = variable_scale(problem, x, stderr=sd)
        if np.all(np.isfinite(sd)):
            return problem.rescaled(s), 0
        return problem.rescaled(np.where(np.isfinite(sd), s, variable_scale(problem, x))), params.size + 1

    problem, n_scale = scaled_at(problem, x0)

    # a loss change below 0.005 / (number of residuals) moves χ² = 2 M L by less than 0.01
    negligible = 0.005 / problem.n_residuals
    if gtol is None:
        gtol = float(np.sqrt(2 * negligible))  # |g| in the scaled variables, curvature ≈ 1
    # a tenth of a standard error: with the curvature about one, χ² = 2 M L rises by one
    # at a distance 1 / √M
    xtol = 0.1 / np.sqrt(problem.n_residuals)
    recorder = _Recorder(problem, progress, checkpoint, should_stop, history)
    best, nfev, message = None, 0, ""

    def optimise(problem, x_start):
        """BFGS from x_start; a failed line search (status ≥ 3) restarts it from where it
        stopped with a fresh Hessian estimate, while that still makes progress. Restarts
        search near where they begin (`RESTART_RADIUS`). Returns (BFGS result, the
        problem it ended on)."""
        nonlocal nfev
        out = None
        recorder.run_best = (np.inf, None)  # losses are comparable within one problem only
        if problem.piecewise:
            recorder.problem = problem
            res = _gradient_only(problem, problem.unbounded(x_start), maxiter, gtol, xtol, recorder)
            nfev += res.nfev
            return res, problem
        for attempt in range(1 + RESTARTS):
            if attempt:
                problem = problem.around(x_start, RESTART_RADIUS)
            recorder.problem = problem
            try:
                res, problem = _bfgs(problem, problem.unbounded(x_start), maxiter, gtol, recorder, negligible)
            except Exception:
                if should_stop is not None and should_stop():
                    raise FitInterrupted(checkpoint) from None
                raise
            nfev += int(res.nfev)
            improved = out is None or float(res.fun) < float(out[0].fun) - negligible
            if out is None or float(res.fun) < float(out[0].fun):
                out = (res, problem)
            # BFGS can end away from its best evaluation (a line search that overshot onto
            # the flat, saturated edge of the parameter range): go back to the best one
            f_best, x_best = recorder.run_best
            if f_best < float(res.fun) - negligible:
                x_start = x_best
            elif int(res.status) < 3 or not improved or _predicted_decrease(res) <= negligible:
                break
            else:
                x_start = np.asarray(problem.bounded(res.x))
        return out

    for start in _start_points(x0, params.size, starts):
        res = optimise(problem, start)
        if best is None or float(res[0].fun) < float(best[0].fun):
            best = res
    # Cusick folds continued from a start fabric far from the fitted one are a pattern the
    # fitted fabric would not form, and bias the fit: re-form them at the fitted fabric
    # (with the measured fold count where known, `refold`) and refit near there (folds
    # formed at one fabric stand for it only nearby), until the fit ends near where its
    # folds formed. The refit is kept even if it fits worse: a closer fit on a pattern
    # formed elsewhere is no evidence for the parameters.
    formed_at = x0  # where the folds of the terms were formed (by make_term)
    for _ in range(FOLD_ROUNDS if any(t.start is not None for t in problem.terms) else 0):
        x = np.asarray(best[1].bounded(best[0].x))
        if np.max(np.abs(x - formed_at)) <= FOLD_MOVE:
            break
        fitted_now = params.fabric(jnp.asarray(x))
        refolded = Problem(params, tuple(refold(t, fitted_now) for t in best[1].terms), threads=threads)
        # Scaled afresh where the folds formed: the start's scale can be far off here (the
        # loss's curvature in B changes with the fold pattern), and then BFGS's gradient
        # tolerance, which assumes a curvature of about one, stops it short. Seen: a DC-only
        # fit stopped at once 0.6 σ from its reading, at +23 % in B (the curvature there
        # about 0.012, from its gradient 0.07 and residual 0.63).
        # Parameters with a known standard error keep the scale it gave.
        refolded, n = scaled_at(refolded, x)
        n_scale += n
        best, formed_at = optimise(refolded.around(x, FOLD_RADIUS), x), x
    def at_optimum(best, problem):
        """x, residuals, drapes, whether all settled, and the uncertainty (cov, sd, mesh
        error, drapes it took) where the fit `best` on `problem` ended."""
        x = np.asarray(problem.bounded(best.x))
        # the residuals by the fit's compiled programs: computed eagerly from `drapes`, op
        # by op, they cost 3 s of small compilations (the second solve of each drape, 0.06 s)
        r = problem.evaluate(x)[0]
        drapes = problem.drapes(jnp.asarray(x))
        settled = all(bool(jnp.all(d.converged)) for d in drapes) and np.all(np.isfinite(r))
        nothing = (np.full((problem.size,) * 2, np.nan), np.full(problem.size, np.nan),
                   np.full(problem.size, np.nan), 0)
        ahead.wait()
        return x, r, drapes, settled, (_uncertainty(problem, x, r, fold_repeats, discretisation,
                                                    [d.positions for d in drapes])
                                       if settled and uncertainty else nothing)

    best, problem = best
    x, r, drapes, settled, (cov, sd_x, err_x, n_jac) = at_optimum(best, problem)
    # Where the mesh errs by more than the tolerance, fit again on finer meshes (sized for
    # the fitted fabric, so the mesh never depends on the start) from where this fit ended
    for _ in range(MAX_REFINEMENTS if discretisation and uncertainty else 0):
        fitted_now = params.fabric(jnp.asarray(x))
        terms = tuple(t if given else (t.refined(fitted_now) or t) for t, given in zip(problem.terms, mesh_given))
        refinable = any(a is not b for a, b in zip(terms, problem.terms))
        if not (refinable and settled and np.max(np.abs(np.nan_to_num(err_x))) > DISCRETISATION_TOLERANCE):
            break
        best, problem = optimise(Problem(params, terms, scale=problem.scale, threads=threads).around(x, RESTART_RADIUS),
                                 x)
        n_before = n_jac
        x, r, drapes, settled, (cov, sd_x, err_x, n_jac) = at_optimum(best, problem)
        n_jac += n_before
    status = int(best.status)
    grad_inf = float(np.max(np.abs(np.asarray(best.jac)))) if best.jac is not None else np.inf
    # BFGS's line search fails where the loss is flat to round-off (or to the kinks of a
    # shadow outline): converged all the same if a Newton step would gain nothing that
    # matters statistically
    # (jax's BFGS has codes of its own above 2: the jump's code is the gradient-only one's)
    jumped_up = isinstance(best, GradientOnlyResult) and status == 4
    converged = settled and (status == 0 or (not jumped_up and _predicted_decrease(best) <= negligible))
    if not settled:
        message = "a fitted drape did not settle (equilibrium solve failed at the optimum)"
    elif converged and getattr(best, "jump", False):
        message = (f"converged in {int(best.nit)} gradient-only BFGS iterations at a jump between fold patterns "
                   f"(the loss's gradient changes sign across it; |grad| {grad_inf:.1e})")
    elif converged:
        kind = "gradient-only BFGS" if isinstance(best, GradientOnlyResult) else "BFGS"
        message = f"converged in {int(best.nit)} {kind} iterations (|grad| {grad_inf:.1e})"
    else:
        why = {1: "reached maxiter", 2: "NaN or inf in the loss"}.get(status, "line search failed")
        if jumped_up:
            why = (f"the loss jumps up by more than {JUMP_ALLOWANCE:.0%} (to another fold pattern) where its "
                   "gradient leads on")
        message = f"did not converge: {why} after {int(best.nit)} iterations (|grad| {grad_inf:.1e})"
        if jumped_up:
            message += ": start nearer the answer, or on a finer mesh"

    fitted = params.fabric(jnp.asarray(x))
    values = params.values(fitted)
    p = params.size
    stderr = {name: np.abs(np.asarray(values[name])) * sd_x[i] for i, name in enumerate(free)}
    # a log-factor error e: the limit of fine meshes is value·exp(−e)
    mesh_error = {name: -np.asarray(values[name]) * np.expm1(-err_x[i]) for i, name in enumerate(free)}
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov[:p, :p] / np.outer(sd_x[:p], sd_x[:p])
    identifiable = {name: bool(np.isfinite(sd_x[i]) and sd_x[i] < UNIDENTIFIABLE) for i, name in enumerate(free)}
    for name, ok in identifiable.items():
        if settled and uncertainty and not ok:
            warnings.warn(f"{name} is not identifiable from these data (relative uncertainty "
                          f"{sd_x[free.index(name)]:.0%}): fix it, or add a measurement that depends on it",
                          IdentifiabilityWarning, stacklevel=2)
    rms = [float(np.sqrt(np.mean((np.asarray(r[rows]) * t.noise) ** 2)))
           for t, rows in zip(problem.terms, problem.term_rows())]
    result = FitResult(
        fabric=fitted, free=free, values=values, stderr=stderr, discretisation=mesh_error, correlation=corr,
        identifiable=identifiable,
        loss=float(0.5 * np.mean(r**2)) if settled else float("nan"), rms=rms, history=recorder.history,
        n_evals=nfev + n_jac + n_scale + len(history), seconds=time.perf_counter() - t0, converged=bool(converged),
        message=message, drapes=drapes, targets=tuple(np.asarray(t.data) for t in problem.terms),
        terms=problem.terms,
    )
    return result


def _warn_single_strip(problem: Problem) -> None:
    """Shear and stretch barely change a hanging strip: warn before spending the time."""
    scenes = {t.scene for t in problem.terms}
    if scenes == {"cantilever"}:
        weak = [n for n in problem.params.names if n.split("_")[0] in ("shear", "stretch")]
        if weak:
            warnings.warn(f"{', '.join(weak)} hardly change(s) a cantilever strip and will not be identifiable "
                          "from strips alone: add a Cusick drape or fix them", IdentifiabilityWarning, stacklevel=3)


def fit(scene: str | Callable, target, *, fabric: Fabric, free: Sequence[str] | str = ("bend",),
        noise: float = 5e-4, starts: int = 1, maxiter: int = 40, gtol: float | None = None,
        progress: Callable[[dict], None] | None = None, checkpoint=None, resume: bool = False,
        should_stop=None, discretisation: bool = True, threads: int | None = None, **scene_kwargs) -> FitResult:
    """Fit the free parameters of `fabric` to one measurement.

    Args:
        scene: "cantilever", "cusick", "tensile", "bias", "garment" (with `garment=` the
            `SewnGarment`, see `fitting.garments`), or a callable `fabric -> Drape` (your
            own scene).
        target: an (M, 3) point cloud in m, a `trimesh.Trimesh`, a path (.ply, .obj, .stl,
            .xyz/.csv, .h5), or for Cusick a shadow contour (r(θ) radii in m, a
            `ShadowContour`, or a shadow image path with `pixel_size=` m per pixel). For
            a garment, its scan: registered, (N, 3), one point per particle, or a point
            cloud of more points anywhere on its surface, registered to the garment first
            (`registered=` True/False overrides the count, see `fitting.garments`).
        fabric: start values; parameters not in `free` stay fixed.
        free: names from `fitting.FREE`, e.g. ("bend",) or ("bend_warp", "bend_weft", "shear").
        **scene_kwargs: passed to the scene (e.g. length=, width=, direction=, seed=).

    See `fit_joint` for the other arguments. Returns a `FitResult`.
    """
    return fit_joint([(scene, target, scene_kwargs)], fabric=fabric, free=free, noise=noise, starts=starts,
                     maxiter=maxiter, gtol=gtol, progress=progress, checkpoint=checkpoint, resume=resume,
                     should_stop=should_stop, discretisation=discretisation, threads=threads)


__all__ = ["FitInterrupted", "FitResult", "IdentifiabilityWarning", "Problem", "UNIDENTIFIABLE", "fit",
           "fit_joint", "read_checkpoint"]
