"""Position constraints applied between time steps.

Held (pinned, clamped) particles are part of the `Scene` (they are simply not degrees of
freedom). Here: Provot's correction of over-elongated springs (the seed paper's remedy for
"super-elastic" springs): an edge longer than (1 + max_strain) × its rest length is
shortened back to that length, both ends moving half-way, or only the free end when the
other is held.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int


def limit_elongation(x: Float[Array, "N 3"], edges: Int[Array, "E 2"], rest: Float[Array, " E"],
                     held: Bool[Array, " N"], max_strain: float, iterations: int = 4) -> Float[Array, "N 3"]:
    """Provot's over-elongation correction, `iterations` Jacobi sweeps over the edges.

    Args:
        x: (N, 3) positions, m.
        edges: (E, 2) structural edges; rest: (E,) their rest lengths, m.
        held: (N,) particles that must not move.
        max_strain: largest allowed stretch (e.g. 0.1 for 10 %).
    """
    i, j = edges[:, 0], edges[:, 1]
    free = (~held).astype(x.dtype)
    # Share of the correction each end takes: half each, all of it if the other is held.
    wi, wj = free[i], free[j]
    total = jnp.maximum(wi + wj, 1e-30)
    wi, wj = wi / total, wj / total
    limit = (1.0 + max_strain) * rest

    def sweep(_, x):
        d = x[j] - x[i]
        length = jnp.linalg.norm(d, axis=1)
        excess = jnp.maximum(length - limit, 0.0) / jnp.maximum(length, 1e-30)
        corr = excess[:, None] * d
        # Jacobi: average the corrections a particle receives from its edges.
        count = jnp.zeros(x.shape[0]).at[i].add(excess > 0).at[j].add(excess > 0)
        delta = jnp.zeros_like(x).at[i].add(wi[:, None] * corr).at[j].add(-wj[:, None] * corr)
        return x + delta / jnp.maximum(count, 1.0)[:, None]

    return jax.lax.fori_loop(0, iterations, sweep, x)
