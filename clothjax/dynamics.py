"""Cloth dynamics as a pure JAX ODE integrated with diffrax.

The state is y = (x, v) of all N particles, (N, 3) each; the vector field is
ẋ = v, v̇ = M⁻¹ f(x, v) with f = −∇E(x) (elastic, gravity, contact, springs) minus
mass-proportional damping and spring dashpots, and v̇ = 0 for held particles (which start at
rest and so stay put). Carrying the held particles along costs a few rows and saves the
gathers and scatters between free and all particles in every step. Any diffrax solver integrates it
(`diffrax.Tsit5` with adaptive steps for accuracy); `SymplecticEuler` is the cloth
simulators' semi-implicit Euler (v₁ = v₀ + h a(x₀, v₀), x₁ = x₀ + h v₁), optionally with
Provot's over-elongation correction after each step.

Explicit steps must resolve the stiffest spring: `stable_time_step` estimates the limit.
For static drapes use `settle`, which needs tens of Newton steps instead of 10⁵ time steps.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .constraints import limit_elongation
from .fabric import Fabric
from .scene import Scene


def vector_field(t, y, args):
    """dy/dt for y = (x, v), (N, 3) each, m and m/s; args = (scene, fabric)."""
    scene, fabric = args
    x, v = y
    scene = scene.with_contacts(x)
    # held particles get zero acceleration: 1/m masked to 0 (a multiply, where a select's
    # derivative is a second select); held masses are replaced first, so that a massless
    # held particle gives no 0·∞ in the derivative with respect to the density
    free = scene.is_free
    inverse_mass = jnp.where(free, 1.0 / jnp.where(free, scene.mass(fabric), 1.0), 0.0)
    return v, scene.forces(x, v, fabric) * inverse_mass[:, None]


def cloth_term() -> diffrax.ODETerm:
    """The cloth ODE as a diffrax term (args = (scene, fabric))."""
    return diffrax.ODETerm(vector_field)


class SymplecticEuler(diffrax.AbstractSolver):
    """Semi-implicit Euler for y = (x, v): v₁ = v₀ + h a(x₀, v₀), then x₁ = x₀ + h v₁.

    Symplectic for conservative forces (bounded energy error, no drift). With
    `max_strain`, each step then applies Provot's correction: edges stretched by more than
    max_strain are shortened back (`iterations` Jacobi sweeps) and the velocities are
    recomputed from the corrected positions.
    """

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation
    max_strain: float | None = None
    iterations: int = 4

    def order(self, terms):
        return 1

    def init(self, terms, t0, t1, y0, args):
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        x0, v0 = y0
        h = jnp.asarray(t1 - t0, dtype=x0.dtype)  # times are float64; keep a float32 state float32
        _, a0 = terms.vf(t0, y0, args)
        v1 = v0 + h * a0
        x1 = x0 + h * v1
        if self.max_strain is not None:
            scene = args[0]
            x1 = limit_elongation(x1, scene.edges, scene.edge_rest, scene.held, self.max_strain, self.iterations)
            v1 = (x1 - x0) / h
        y1 = (x1, v1)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


class Trajectory(eqx.Module):
    """Result of `simulate`: saved times (T,), positions and velocities (T, N, 3) of all
    particles (held ones included), SI units."""

    ts: Float[Array, " T"]
    positions: Float[Array, "T N 3"]
    velocities: Float[Array, "T N 3"]


def stable_time_step(scene: Scene, fabric: Fabric) -> Float[Array, ""]:
    """A conservative explicit time-step limit, s: 2 / ω_max with ω_max² bounded by the
    Gershgorin row sums of M⁻¹K at the start shape."""
    if scene.bending_preconditioner is None:
        rows = scene.layout.abs_row_sums(scene.tangent_stiffness(scene.positions, fabric))
    else:  # the assembled stiffness holds a stand-in for the bending: take the bending's own rows
        rows = scene.layout.abs_row_sums(scene.tangent_stiffness(scene.positions, fabric, scene.layout.zeros()))
        rows = rows + jnp.repeat(scene.bending.abs_row_sums(fabric, scene.n_particles)[scene.free], 3)
    m = jnp.repeat(scene.mass(fabric)[scene.free], 3)
    return 2.0 / jnp.sqrt(jnp.max(rows / m))


def simulate(
    scene: Scene,
    fabric: Fabric,
    t1: float,
    *,
    dt: float,
    solver: diffrax.AbstractSolver | None = None,
    saveat: diffrax.SaveAt | None = None,
    x0: Float[Array, "N 3"] | None = None,
    v0: Float[Array, "N 3"] | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController = diffrax.ConstantStepSize(),
    adjoint: diffrax.AbstractAdjoint | None = None,
    max_steps: int | None = 1_000_000,
    max_speed: float = 100.0,
    throw: bool = True,
) -> Trajectory:
    """Integrate the cloth from t = 0 to t1 (s) with diffrax.

    Args:
        scene, fabric: the cloth (held particles stay at `scene.positions`).
        t1: end time, s.
        dt: (initial) step, s.
        solver: a diffrax solver (default `SymplecticEuler()`).
        saveat: what to save (default: the final state).
        x0, v0: (N, 3) start positions and velocities (default: scene.positions, rest).
        adjoint: how gradients flow through the solve (a diffrax adjoint). Default: with a
            constant step, keep every step's state for the backward pass when that takes
            at most `CHECKPOINT_BYTES` (no recomputation: measured 1.26× faster than
            diffrax's default binomial checkpointing through 960 steps), else
            diffrax's `RecursiveCheckpointAdjoint` with its default checkpoints.
        max_speed: a particle faster than this (m/s) means the integration blew up.

    Differentiable (jax.grad) through the solve with respect to fabric and scene.
    """
    solver = SymplecticEuler() if solver is None else solver
    saveat = diffrax.SaveAt(t1=True) if saveat is None else saveat
    x_start = scene.positions if x0 is None else jnp.asarray(x0, dtype=scene.positions.dtype)
    x_start = jnp.where(scene.is_free[:, None], x_start, scene.positions)
    v_start = jnp.zeros_like(x_start) if v0 is None else jnp.asarray(v0, dtype=x_start.dtype)
    y0 = (x_start, jnp.where(scene.is_free[:, None], v_start, 0.0))
    if adjoint is None:
        checkpoints = _store_all_steps(t1, dt, stepsize_controller, max_steps, x_start)
        adjoint = diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints)
        if checkpoints is not None:
            # with as many checkpoints as max_steps, equinox's backward loop only steps
            # back; with fewer, every backward step also recomputes a forward step
            max_steps = checkpoints
    # diffrax promotes the state to the dtype of the times: a float32 scene keeps float32
    # times (float64 ones would double every step's memory traffic)
    time = lambda t: jnp.asarray(t, dtype=x_start.dtype)
    sol = diffrax.diffeqsolve(
        cloth_term(), solver, t0=time(0.0), t1=time(t1), dt0=time(dt), y0=y0, args=(scene, fabric), saveat=saveat,
        stepsize_controller=stepsize_controller, adjoint=adjoint, max_steps=max_steps, throw=throw,
    )
    positions, velocities = sol.ys
    if throw:
        bad = ~jnp.all(jnp.isfinite(positions)) | (jnp.max(jnp.abs(velocities)) > max_speed)
        positions = eqx.error_if(
            positions, bad,
            "simulate blew up (NaN positions or particles faster than max_speed): the time step is "
            "too large for the stiffest spring; use dt <= clothjax.stable_time_step(scene, fabric), "
            "an adaptive solver (diffrax.Tsit5 with a PIDController), or settle() for a static drape",
        )
    return Trajectory(sol.ts, positions, velocities)


CHECKPOINT_BYTES = 2**30
"""Memory `simulate` may spend on keeping every step's state for gradients, bytes."""


def _store_all_steps(t1, dt, controller, max_steps, x) -> int | None:
    """Checkpoints for storing every step, if they fit in `CHECKPOINT_BYTES`, else None."""
    if not isinstance(controller, diffrax.ConstantStepSize) or max_steps is None:
        return None
    try:
        steps = int(np.ceil(float(t1) / float(dt) * (1 + 1e-6))) + 1
    except (TypeError, jax.errors.ConcretizationTypeError):  # traced times
        return None
    steps = min(steps, max_steps)
    return steps if steps * 2 * x.size * x.dtype.itemsize <= CHECKPOINT_BYTES else None


def total_energy(scene: Scene, fabric: Fabric, x: Float[Array, "N 3"], v: Float[Array, "N 3"]) -> Float[Array, ""]:
    """Kinetic + potential energy of a state, J."""
    return 0.5 * jnp.sum(scene.mass(fabric)[:, None] * v**2) + scene.with_contacts(x).potential_energy(x, fabric)
