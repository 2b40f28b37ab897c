"""Friction between the cloth and the bodies it rests on, lagged as in IPC.

A static drape has no velocities, so friction acts against the slip from an anchor: the
position x̄_i where a settle starts, with the contact's normal force λ_i and normal n_i
there held fixed during the settle (lagged; Li et al. 2020, "Incremental Potential
Contact", §5). The friction potential is

    E = μ Σ_i λ_i f₀(|T_i (x_i − x̄_i)|),   T_i = I − n_i n_iᵀ,

with f₀ IPC's smoothed absolute value: f₀(y) = y beyond the slip length ε (a slipping
particle is held back by the Coulomb force μ λ_i, whichever way it slid), and
f₀(y) = −y³/(3ε²) + y²/ε + ε/3 below it (a sticking particle is held by a stiff tangential
spring, 2 μ λ / ε at y = 0). Only the tangential slip is resisted: the normal motion is the
contact penalty's. A particle not touching a body at its anchor has λ = 0.

Without friction a garment on a body has modes of almost no energy (a skirt turning about
the waist), along which small torques (the seams' bending, the mesh's asymmetry) carry it
far and the Newton steps crawl; with it the garment stays where it was put on, as a real
one does.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int

FRICTION = 0.3
"""Default friction coefficient μ of cloth on a body (cotton on skin and on a dress form
measure 0.25–0.6; CLO's default is 0.3)."""

CONTACT_PRESSURE = 1e-2
"""Pressure, Pa, from which a particle counts as touching the body when friction is anchored:
0.5 % of the weight of the lightest fabrics (0.02 kg/m²: 0.2 Pa)."""

SLIP = 1e-3
"""Default slip length ε, m: below it a particle sticks (an elastic tangential spring)."""


class Friction(eqx.Module):
    """Lagged Coulomb friction of each particle against the body (module docstring).

    Attributes:
        anchors: (N, 3) x̄, where each particle's slip is measured from, m.
        normals: (N, 3) n, the contact normal at each anchor (unit, or 0 without contact).
        normal_force: (N,) λ, the contact force at each anchor, N (0: not in contact).
        coefficient: μ, dimensionless.
        slip: ε, m.
    """

    anchors: Float[Array, "N 3"]
    normals: Float[Array, "N 3"]
    normal_force: Float[Array, " N"]
    coefficient: Float[Array, ""]
    slip: Float[Array, ""]

    def __init__(self, anchors: ArrayLike, normals: ArrayLike, normal_force: ArrayLike,
                 coefficient: ArrayLike = FRICTION, slip: ArrayLike = SLIP):
        self.anchors = jnp.asarray(anchors, dtype=float)
        self.normals = jnp.asarray(normals, dtype=float)
        self.normal_force = jnp.asarray(normal_force, dtype=float)
        self.coefficient = jnp.asarray(coefficient, dtype=float)
        self.slip = jnp.asarray(slip, dtype=float)

    @classmethod
    def none(cls, n: int, coefficient: ArrayLike = FRICTION, slip: ArrayLike = SLIP) -> "Friction":
        """Friction of n particles none of which touches a body (every λ = 0): the same
        arrays as friction in contact, so one compiled solve serves both."""
        return cls(jnp.zeros((n, 3)), jnp.zeros((n, 3)), jnp.zeros(n), coefficient, slip)

    def anchored(self, x: Float[Array, "N 3"], contact, area: Float[Array, " N"]) -> "Friction":
        """This friction lagged at positions x: the normal force and normal of `contact`
        (`clothjax.Contact`) on particles of rest area `area` (m²) there, and anchors at x
        for the particles that were not in contact at the last anchoring. A particle already
        in contact keeps its anchor: re-anchored every time, it would creep by its stick
        slip at each anchoring, and a garment settled in rounds would slide round the body
        as if frictionless, a millimetre a round."""
        force = jax.vmap(jax.grad(lambda y, a: contact.energy(y[None], a[None])))(x, area)
        # In contact: pressed by at least CONTACT_PRESSURE. The penalty's stiffness builds
        # up from zero at the margin (`contact.ONSET`): a particle just inside it, passing
        # by, is pressed by far less than cloth resting there under its weight.
        magnitude = jnp.linalg.norm(force, axis=1)
        magnitude = jnp.where(magnitude >= CONTACT_PRESSURE * area, magnitude, 0.0)
        normals = force / jnp.where(magnitude > 0, magnitude, 1.0)[:, None]
        anchors = jnp.where((self.normal_force > 0)[:, None], self.anchors, x)
        # lagged: constants of the settle that follows (IPC's), not functions of its inputs
        stop = jax.lax.stop_gradient
        return Friction(stop(anchors), stop(normals), stop(magnitude), self.coefficient, self.slip)

    def _slip(self, x: Float[Array, "N 3"]) -> tuple[Array, Array]:
        """(|t|², |t|) of each particle's tangential slip t from its anchor."""
        d = x - self.anchors
        t = d - jnp.sum(d * self.normals, axis=1, keepdims=True) * self.normals
        s = jnp.sum(t * t, axis=1)
        # |t| with a zero derivative, not NaN, at t = 0 (every particle sits on its anchor
        # when a settle starts)
        y = jnp.where(s > 0, jnp.sqrt(jnp.where(s > 0, s, 1.0)), 0.0)
        return s, y

    def energy(self, x: Float[Array, "N 3"]) -> Float[Array, ""]:
        """μ Σ λ f₀(|slip|), J."""
        s, y = self._slip(x)
        eps = self.slip
        # the stick part in |t|² itself, so that its Hessian at t = 0 is the stick spring's
        # (through |t| it would be lost to the zero derivative above)
        f0 = jnp.where(y < eps, -s * y / (3 * eps**2) + s / eps + eps / 3, y)
        return self.coefficient * jnp.sum(self.normal_force * f0)

    def tangent_stiffness(self, x: Float[Array, "N 3"], free: Int[Array, " n"]) -> Float[Array, "n 3 3"]:
        """The 3×3 blocks μ λ f₁(y)/y T of the free particles, N/m: IPC's positive
        semi-definite stand-in for the friction's Hessian (f₁ = f₀′: the stick spring
        2 μ λ / ε at y = 0, softening to the sliding μ λ / y)."""
        _, y = self._slip(x)
        y = y[free]
        eps = self.slip
        f1_over_y = jnp.where(y < eps, 2.0 / eps - y / eps**2, 1.0 / jnp.where(y > 0, y, 1.0))
        n = self.normals[free]
        tangent = jnp.eye(3) - n[:, :, None] * n[:, None, :]
        return (self.coefficient * self.normal_force[free] * f1_over_y)[:, None, None] * tangent

