"""Tethers: zero-length springs from the cloth's particles to fixed points in space.

A guide more than physics: `settle` with stiff tethers pulls a drape onto a measured shape
(a 3D scan), so that the solve lands on the measurement's fold pattern, and weak ones hold
what the fabric does not determine there (a frictionless garment's turn about the body;
see `fitting.garments`). The energy is ½ k Σ_i A_i w_i |x_i − t_i|² with k a pressure per
unit distance (N/m³, like the body contact's), A_i the particle's rest area and
w_i ∈ [0, 1] its weight (0: untethered), so the pull is the same at any mesh resolution.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int


class Tethers(eqx.Module):
    """Zero-length springs from particles to `targets`.

    Attributes:
        targets: (N, 3) the point each particle is pulled to, m.
        weight: (N,) 0–1, how strongly each particle is pulled (0: not tethered).
        stiffness: k, N/m³ (N/m per m² of cloth).
    """

    targets: Float[Array, "N 3"]
    weight: Float[Array, " N"]
    stiffness: Float[Array, ""]

    def __init__(self, targets: ArrayLike, stiffness: ArrayLike, weight: ArrayLike | None = None):
        self.targets = jnp.asarray(targets, dtype=float)
        n = self.targets.shape[0]
        self.weight = jnp.ones(n) if weight is None else jnp.broadcast_to(jnp.asarray(weight, dtype=float), (n,))
        self.stiffness = jnp.asarray(stiffness, dtype=float)

    def energy(self, x: Float[Array, "N 3"], area: Float[Array, " N"]) -> Float[Array, ""]:
        """½ k Σ A w |x − t|², J, for particles of rest area `area` (m²)."""
        return 0.5 * self.stiffness * jnp.sum(area * self.weight * jnp.sum((x - self.targets) ** 2, axis=1))

    def tangent_stiffness(self, area: Float[Array, " N"], free: Int[Array, " n"]) -> Float[Array, "n 3 3"]:
        """The 3×3 stiffness k A w I (exact: the energy is quadratic) of each of the particles
        `free`, N/m, for rest areas `area` (m²)."""
        return (self.stiffness * area[free] * self.weight[free])[:, None, None] * jnp.eye(3)
