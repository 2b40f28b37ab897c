"""Distances between a simulated drape and a measurement that need no correspondences.

- `point_to_surface`: for each measured point, the distance to the nearest point of the
  simulated surface (one-sided, so a partial scan of one side is fine: unseen cloth costs
  nothing);
- `robust`: pseudo-Huber residuals, so a few stray scan points (a clamp, the table) do not
  drag the fit;
- `sorted_radii` and `binned_profile`: Cusick folds form at random angles, so shadows are
  compared by their sorted radius profiles (invariant to rotation and mirroring); a 3D
  scan's shadow is its outermost radius per angular bin.

All functions are pure JAX and differentiable in the simulated positions.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int

CANDIDATES = 8
"""Triangles tried per measured point: those with the nearest centroids."""


def _safe_norm2(v):
    return jnp.sum(v * v, axis=-1)


def _segment_distance2(p, a, b):
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, -1) / jnp.maximum(_safe_norm2(ab), 1e-300), 0.0, 1.0)
    return _safe_norm2(p - (a + t[..., None] * ab))


def triangle_distance2(p: Float[Array, "... 3"], a, b, c) -> Float[Array, "..."]:
    """Squared distance from points p to triangles (a, b, c), m² (all (..., 3))."""
    n = jnp.cross(b - a, c - a)
    nn = jnp.maximum(_safe_norm2(n), 1e-300)
    w = p - a
    # barycentric coordinates of the projection of p on the triangle's plane
    beta = jnp.sum(jnp.cross(w, c - a) * n, -1) / nn
    gamma = jnp.sum(jnp.cross(b - a, w) * n, -1) / nn
    inside = (beta >= 0) & (gamma >= 0) & (beta + gamma <= 1)
    plane = jnp.sum(w * n, -1) ** 2 / nn
    edges = jnp.minimum(jnp.minimum(_segment_distance2(p, a, b), _segment_distance2(p, b, c)),
                        _segment_distance2(p, c, a))
    return jnp.where(inside, plane, edges)


def point_to_surface(points: Float[Array, "M 3"], positions: Float[Array, "N 3"],
                     faces: Int[Array, "F 3"], batch_size: int = 256) -> Float[Array, " M"]:
    """Distance from each measured point to the simulated surface, m, shape (M,).

    The nearest triangle is searched among the `CANDIDATES` with the nearest centroids
    (not differentiated); the distance to it is differentiable in `positions`. Points are
    searched `batch_size` at a time (all at once up to twice that), which bounds the memory
    of the point-to-centroid distances.
    """
    tri = positions[faces]  # (F, 3, 3)
    centroids = lax.stop_gradient(tri.mean(1))
    k = min(CANDIDATES, faces.shape[0])

    def nearest(p):
        d2c = _safe_norm2(p[:, None, :] - centroids[None])
        _, idx = lax.top_k(-d2c, k)  # (B, k)
        t = tri[idx]  # (B, k, 3, 3)
        d2 = triangle_distance2(p[:, None, :], t[..., 0, :], t[..., 1, :], t[..., 2, :])
        return jnp.min(d2, axis=-1)

    m = points.shape[0]
    if m <= 2 * batch_size:  # a loop of one or two batches costs more to compile than it saves
        d2 = nearest(points)
    else:
        pad = (-m) % batch_size
        padded = jnp.concatenate([points, jnp.broadcast_to(points[:1], (pad, 3))]) if pad else points
        d2 = lax.map(nearest, padded.reshape(-1, batch_size, 3)).reshape(-1)[:m]
    # sqrt with a finite derivative at a point lying exactly on the surface
    return jnp.sqrt(d2 + 1e-24)


def robust(r: Float[Array, " M"], scale: float = 3.0) -> Float[Array, " M"]:
    """Pseudo-Huber residuals: ≈ r for |r| ≪ scale, growing like √(2·scale·|r|) beyond, so
    that Σ robust(r)² is quadratic near zero and linear in |r| for outliers. r and scale in
    units of the measurement noise."""
    z = (r / scale) ** 2
    return scale * jnp.sqrt(2.0 * (jnp.sqrt(1.0 + z) - 1.0) + 1e-30) * jnp.sign(r + 1e-300)


def sorted_radii(radius: Float[Array, "... K"]) -> Float[Array, "... K"]:
    """A rotation- and mirror-invariant descriptor of a shadow contour: its radii, sorted."""
    return jnp.sort(radius, axis=-1)


def binned_profile(points: np.ndarray, n_angles: int = 360) -> tuple[np.ndarray, np.ndarray]:
    """The shadow profile of a measured point cloud: the largest horizontal radius of the
    points in each of n_angles angular bins about the vertical axis, m, and which bins hold
    any point. Returns (radius (n,), covered (n,) bool)."""
    theta = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    r = np.hypot(points[:, 0], points[:, 1])
    k = np.minimum((theta / (2 * np.pi) * n_angles).astype(int), n_angles - 1)
    radius = np.zeros(n_angles)
    np.maximum.at(radius, k, r)
    covered = np.zeros(n_angles, bool)
    covered[k] = True
    return radius, covered


__all__ = ["binned_profile", "point_to_surface", "robust", "sorted_radii", "triangle_distance2"]
