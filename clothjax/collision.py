"""Self-collision: a particle is kept away from the cloth's own triangles that come too close.

Layers of one cloth (the two sides of a sleeve, a pleat's folds, a collar lying on the body
of a shirt) must not pass through each other. A penalty, however stiff, gives way where the
seams or the membrane push hard enough (a sewn tube flattened by its seams was pushed
through itself by a penalty at the body contact's stiffness), so clothjax uses the log
barrier of incremental potential contact (IPC; Li et al., SIGGRAPH 2020) between every
particle p and every triangle f of the cloth outside p's own neighbourhood:

    E = ½ k h² Σ_(p, f) A_p β(s(p, f) / h),   β(r) = −(r − 1)² ln r for r < 1, 0 beyond,

with s the distance from p to the triangle (closest point on the triangle, its edges or its
corners), h the cloth's thickness, k a stiffness (N/m³) and A_p the particle's rest area, so
the barrier does not depend on the mesh resolution. β grows without bound as a particle
nears a triangle, and the distance over the triangle's face is signed by the side the
particle was on when the candidates were found: a particle that has gone through has
s < 0 and infinite energy, so the Newton solver's line search never accepts such a step. The
triangle's corners take the reaction, through ∂s/∂x. The cloth near the particle is
excluded: the triangles touching the particles within a few edges of it in its panel (as
many as span the search radius), and across a seam only those touching its seam partner's
neighbours; it is near the particle in the rest state, and how it folds there is the
bending's business. The two sides of a seam often fold flat onto each other (a sleeve's
underseam, an armhole), so beyond the seam's own ring they are kept apart like any layers.

Only pairs closer than the search radius h + `margin` can feel the barrier, so the pairs are
found by a k-d tree on the host (`candidates`, an FFI host function, `clothjax.hostcall`:
works under `jit` and `vmap`, and lets the programs be cached across processes) and kept in
the `SelfCollision` as data. `settle` refreshes them before every Newton step and limits every particle's move in a step to half the margin, so no pair outside the
list can come within h during the step; `simulate` refreshes them at every evaluation of the
forces (its time step must resolve the barrier: a fast particle is not stopped by a line
search there). Edge–edge proximity is not modelled: two layers are kept apart by their
particles, and an edge can still slip through another layer between its particles.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, ArrayLike, Float, Int

from .hostcall import HostFunction, Interned, digest
from .mesh import unique_edges


def _point_triangle(p, a, b, c, xp=jnp):
    """(inside, height, edge): whether p projects into the triangle, p's signed height
    above its plane (m, along (b − a) × (c − a)), and its distance to the triangle's edges, m."""
    ab, ac, ap = b - a, c - a, p - a
    dot = lambda u, v: xp.sum(u * v, axis=-1)
    n = xp.cross(ab, ac)
    nn = dot(n, n)
    # a degenerate (collapsed) triangle has no plane: its edges give the distance, and the
    # plane's branch must stay finite for the derivative of the `where`s that use it
    flat = nn > 1e-30 * dot(ab, ab) * dot(ac, ac)
    nn = xp.where(flat, nn, 1.0)
    # barycentric coordinates of p's projection on the triangle's plane
    v = dot(xp.cross(ap, ac), n) / nn
    w = dot(xp.cross(ab, ap), n) / nn
    inside = flat & (v >= 0) & (w >= 0) & (v + w <= 1)
    height = dot(ap, n) / xp.sqrt(nn)

    def segment(q0, q1):  # squared distance to the segment q0–q1
        e = q1 - q0
        ee = dot(e, e)
        t = xp.clip(dot(p - q0, e) / xp.where(ee > 0, ee, 1.0), 0.0, 1.0)
        r = p - (q0 + t[..., None] * e)
        return dot(r, r)

    squared = xp.minimum(xp.minimum(segment(a, b), segment(b, c)), segment(c, a))
    # safe at contact: sqrt's derivative at 0 is infinite
    return inside, height, xp.sqrt(squared + 1e-24)


def point_triangle_distance(p, a, b, c, xp=jnp):
    """Distance from points to triangles, m: (..., 3) each → (...,). Works with NumPy
    (`xp=np`) and JAX alike (one definition for the host search and the energy)."""
    inside, height, edge = _point_triangle(p, a, b, c, xp)
    return xp.where(inside, xp.abs(height), edge)


def _signed_gap(p, a, b, c, side):
    """The distance from p to the triangle abc, m, signed over its face by `side` (±1: the
    side of the plane p is expected on)."""
    inside, height, edge = _point_triangle(p, a, b, c)
    return jnp.where(inside, side * height, edge)


def barrier(r):
    """IPC's log barrier, −(r − 1)² ln r for 0 < r < 1, 0 beyond, +∞ at r ≤ 0 (C² at r = 1)."""
    safe = jnp.where((r > 0) & (r < 1), r, 0.5)
    value = jnp.where(r < 1, -((safe - 1.0) ** 2) * jnp.log(safe), 0.0)
    return jnp.where(r > 0, value, jnp.inf)


def _sewn_points(n: int, joined: np.ndarray | None) -> np.ndarray:
    """(n,) the cloth point each particle is: seam partners (and their partners) share one."""
    if joined is None or not len(joined):
        return np.arange(n)
    from scipy.sparse.csgraph import connected_components

    pairs = np.asarray(joined, np.int64).reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _near_faces(points: np.ndarray, x: np.ndarray, faces: np.ndarray, radius: float):
    """(i, f): every point i and triangle f whose centroid is within radius + the largest
    circumscribed distance of any triangle (a superset of those within `radius`)."""
    from scipy.spatial import cKDTree

    corners = x[faces]
    centroid = corners.mean(1)
    reach = np.sqrt(((corners - centroid[:, None]) ** 2).sum(-1)).max() + radius
    near = cKDTree(points).sparse_distance_matrix(cKDTree(centroid), reach, output_type="ndarray")
    return near["i"].astype(np.int64), near["j"].astype(np.int64)


class _Neighbourhood:
    """Host-side data of the search: the faces, and the (particle, face) pairs that never
    count (sorted keys particle · F + face): the triangles touching the particles within
    `rings` edges of it within its panel, and across a seam those touching the seam
    partner's edge neighbours (seam partners are one point)."""

    def __init__(self, faces: np.ndarray, n_particles: int, joined: np.ndarray, rings: int, key: int):
        self.faces, self.key = faces, key
        self.built_from = (faces, n_particles, joined, rings)
        n, f = n_particles, len(faces)
        incidence = sp.csr_matrix((np.ones(3 * f), (faces.reshape(-1), np.repeat(np.arange(f), 3))), shape=(n, f))
        one = lambda e: sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        identity = sp.identity(n, format="csr")
        edges = one(unique_edges(faces))
        point = _sewn_points(n, joined)
        members = sp.csr_matrix((np.ones(n), (np.arange(n), point)), shape=(n, n))
        same = members @ members.T  # particles that are one point of the sewn cloth
        step = identity + edges + edges.T  # one edge across a panel
        near = identity
        for _ in range(max(rings, 1)):
            near = (near @ step).astype(bool).astype(np.float64)
        # Across a seam only the seam's own edges: its two sides often fold flat onto each
        # other (a sleeve's underseam), and within `rings` of the seam they would be free
        # to pass through each other.
        near = near + same @ step @ same
        near = (near @ incidence).tocoo()
        self.excluded = np.unique(near.row.astype(np.int64) * f + near.col)

    def __reduce__(self):  # pickled as what it is built from (a saved program's key names it so)
        return _neighbourhood, self.built_from


# a neighbourhood lives as long as a scene holds it
_NEIGHBOURHOODS: Interned[_Neighbourhood] = Interned("cloth for self-collision")


def _neighbourhood(faces: np.ndarray, n_particles: int, joined: np.ndarray, rings: int) -> _Neighbourhood:
    """The `_Neighbourhood` of these arguments, interned by their digest: cloths of one mesh
    share it (and their compiled programs), and a compiled program names it by the digest,
    the same in every process that builds the scene."""
    key = digest(faces, n_particles, joined, rings)
    return _NEIGHBOURHOODS.get(key, lambda: _Neighbourhood(faces, n_particles, joined, rings, key))


def _host_candidates(args, results):
    (key, radius, x), (pairs,) = args, results
    pairs[...] = _search(_NEIGHBOURHOODS[key], x, float(radius), pairs.shape[0])


_candidates = HostFunction("clothjax_self_collision_candidates", _host_candidates)


class SelfCollision(eqx.Module):
    """Particle–triangle barrier within one cloth (see the module's docstring).

    Attributes:
        faces: (F, 3) the cloth's triangles (particle indices).
        stiffness: k, N/m³: the barrier's energy is ½ k A_p h² β(s/h).
        thickness: h, the distance kept between a particle and another layer, m.
        margin: how much farther than h the candidate pairs reach, m; `settle` moves no
            particle more than margin / 2 in one Newton step.
        pairs: (C, 3) candidate (particle, face, side) triples, −1 where unused; side is
            the side of the face's plane (±1) the particle was on when they were found.
            Refreshed by `with_candidates`.
    """

    faces: Int[Array, "F 3"]
    stiffness: Float[Array, ""]
    pairs: Int[Array, "C 3"]
    thickness: float = eqx.field(static=True)
    margin: float = eqx.field(static=True)
    neighbourhood: _Neighbourhood = eqx.field(static=True)

    @classmethod
    def build(cls, faces: ArrayLike, positions: ArrayLike, *, thickness: float, stiffness: float = 1e6,
              margin: float | None = None, joined: ArrayLike | None = None, uv: ArrayLike | None = None,
              capacity: int | None = None) -> "SelfCollision":
        """Self-collision of a cloth with these triangles, its candidates found at `positions`.

        Args:
            faces: (F, 3) triangles.
            positions: (N, 3) positions at which the first candidates are found, m; no
                layer may cross another there.
            thickness: h, m (> 0).
            stiffness: k, N/m³ (> 0).
            margin: search radius beyond h, m (default 2 h).
            joined: (S, 2) particle pairs that are one point of the cloth (seams): their
                triangles are each other's neighbourhood.
            uv: (N, 2) material coordinates, m: with them a particle's neighbourhood
                reaches as many edges across its panel as span the search radius h +
                margin (at least one), so that the cloth near a particle, which the
                search would find at every step, is never a candidate; a fold tighter
                than that is left to the bending. Across a seam it reaches one edge.
            capacity: the most candidate pairs kept (default 4 per particle); beyond it the
                closest are kept.
        """
        if not (isinstance(thickness, (int, float)) and math.isfinite(thickness) and thickness > 0):
            raise ValueError(f"self-collision thickness must be a positive length in metres, got {thickness!r}")
        if not (math.isfinite(float(stiffness)) and float(stiffness) > 0):
            raise ValueError(f"self-collision stiffness must be positive (N/m³), got {stiffness!r}")
        margin = 2.0 * thickness if margin is None else float(margin)
        if not (math.isfinite(margin) and margin > 0):
            raise ValueError(f"self-collision margin must be a positive length in metres, got {margin!r}")
        faces = np.asarray(faces, np.int64)
        positions = np.asarray(positions, np.float64)
        joined = np.zeros((0, 2), np.int64) if joined is None else np.asarray(joined, np.int64).reshape(-1, 2)
        capacity = 4 * len(positions) if capacity is None else int(capacity)
        rings = 1
        if uv is not None:
            uv = np.asarray(uv, np.float64)
            edge = np.linalg.norm(uv[faces] - uv[np.roll(faces, 1, axis=1)], axis=-1)
            rings = max(1, math.ceil((thickness + margin) / np.median(edge)))
        neighbourhood = _neighbourhood(faces, len(positions), joined, rings)
        pairs = _search(neighbourhood, positions, thickness + margin, capacity)
        return cls(jnp.asarray(faces, jnp.int32), jnp.asarray(stiffness, dtype=float), jnp.asarray(pairs),
                   float(thickness), margin, neighbourhood)

    @property
    def max_step(self) -> float:
        """The farthest a particle may move between two refreshes of the candidates, m."""
        return 0.5 * self.margin

    def candidates(self, x: Float[Array, "N 3"]) -> Int[Array, "C 3"]:
        """The (particle, face, side) triples closer than thickness + margin at x (host search)."""
        return _candidates(jax.ShapeDtypeStruct(self.pairs.shape, jnp.int32), jnp.asarray(self.neighbourhood.key),
                           jnp.asarray(self.thickness + self.margin, jnp.float64),
                           jax.lax.stop_gradient(x).astype(jnp.float64))

    def with_candidates(self, x: Float[Array, "N 3"]) -> "SelfCollision":
        """This self-collision with its candidates found at x."""
        return eqx.tree_at(lambda s: s.pairs, self, self.candidates(x))

    def _gaps(self, x, pairs):
        """(C,) each candidate's distance to its triangle, m, counted negative when it has
        gone through the triangle to the other side since the candidates were found."""
        p, f = jnp.maximum(pairs[:, 0], 0), jnp.maximum(pairs[:, 1], 0)
        corners = x[self.faces[f]]
        return _signed_gap(x[p], corners[:, 0], corners[:, 1], corners[:, 2], pairs[:, 2])

    def _pair_energies(self, x, area):
        # unused slots read as far apart before the barrier: an infinite value masked after
        # it would still give NaN derivatives (with respect to k, h or the areas)
        r = jnp.where(self.pairs[:, 0] >= 0, self._gaps(x, self.pairs) / self.thickness, 2.0)
        return 0.5 * self.stiffness * self.thickness**2 * area[jnp.maximum(self.pairs[:, 0], 0)] * barrier(r)

    def energy(self, x: Float[Array, "N 3"], area: Float[Array, " N"]) -> Float[Array, ""]:
        """Barrier energy, J, for particles of rest area `area` (m²): +∞ once a particle has
        passed through a triangle (so `settle`'s line search never accepts a step that does)."""
        return jnp.sum(self._pair_energies(x, area))

    def tangent_stiffness(self, x: Float[Array, "N 3"], area: Float[Array, " N"]) -> Float[Array, "N 3 3"]:
        """Per-particle 3×3 blocks of the barrier's Gauss–Newton stiffness (φ''(s) ∇s ∇sᵀ,
        the couplings between a particle and its triangle's corners left out), N/m: the
        preconditioner's share; the Newton steps use the exact Hessian."""
        h = self.thickness

        def blocks(pair, a_p):
            ids = jnp.concatenate([jnp.maximum(pair[0], 0)[None], self.faces[jnp.maximum(pair[1], 0)]])  # (4,)
            gap = lambda y: _signed_gap(y[0], y[1], y[2], y[3], pair[2])
            s, g = jax.value_and_grad(gap)(x[ids])  # (4, 3): the particle and its triangle's corners
            s = jnp.where(pair[0] >= 0, s, 2.0 * h)
            phi = lambda s: 0.5 * self.stiffness * h**2 * a_p * barrier(s / h)
            k = jax.grad(jax.grad(phi))(s)  # 0 for unused slots (read as far apart)
            k = jnp.where(jnp.isfinite(k), k, 0.0)
            return ids, k * g[:, :, None] * g[:, None, :]

        ids, b = jax.vmap(blocks)(self.pairs, area[jnp.maximum(self.pairs[:, 0], 0)])
        return jnp.zeros((x.shape[0], 3, 3), x.dtype).at[ids.reshape(-1)].add(b.reshape(-1, 3, 3))


def _search(neighbourhood: _Neighbourhood, x: np.ndarray, radius: float, capacity: int) -> np.ndarray:
    """(capacity, 3) int32 (particle, face, side) triples closer than `radius`, −1-padded:
    the closest `capacity` of them if there are more. side: ±1, the side of the face's
    plane the particle is on."""
    faces = neighbourhood.faces
    out = -np.ones((capacity, 3), np.int32)
    if not np.all(np.isfinite(x)):
        return out  # the solver reports the NaN; no pairs to find
    p, f = _near_faces(x, x, faces, radius)
    keys = p * len(faces) + f
    ex = neighbourhood.excluded
    pos = np.minimum(np.searchsorted(ex, keys), len(ex) - 1)
    keep = ex[pos] != keys if len(ex) else np.ones(len(keys), bool)
    p, f = p[keep], f[keep]
    order = np.argsort(p * len(faces) + f, kind="stable")  # the same pairs in the same order, however found
    p, f = p[order], f[order]
    c = x[faces[f]]
    inside, height, edge = _point_triangle(x[p], c[:, 0], c[:, 1], c[:, 2], xp=np)
    d = np.where(inside, np.abs(height), edge)
    close = d < radius
    p, f, d, side = p[close], f[close], d[close], np.where(height[close] < 0, -1, 1)
    if len(p) > capacity:
        best = np.sort(np.argsort(d, kind="stable")[:capacity])
        p, f, side = p[best], f[best], side[best]
    out[: len(p), 0], out[: len(p), 1], out[: len(p), 2] = p, f, side
    return out


def crossings(positions: ArrayLike, faces: ArrayLike, joined: ArrayLike | None = None) -> np.ndarray:
    """Where a layer passes through another: the (edge, face) pairs of a mesh whose edge
    (two particles) pierces a triangle that does not touch it.

    Args:
        positions: (N, 3) particle positions, m.
        faces: (F, 3) triangles.
        joined: (S, 2) particle pairs that are one point of the cloth (seams): an edge
            touches a triangle through them too (the two sides of a sewn seam fold
            against each other without crossing).

    Returns:
        (K, 3) int array of (particle, particle, face): empty for a cloth whose layers do
        not cross. A layer that has passed wholly through another, pierced only where it
        is sewn to it (its edges leave the seam on the wrong side), is not seen.
    """
    x, faces = np.asarray(positions, np.float64), np.asarray(faces, np.int64)
    edges = unique_edges(faces)
    half = 0.5 * np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
    e, f = _near_faces(x[edges].mean(1), x, faces, half.max())
    point = _sewn_points(len(x), joined)
    corner_points, ends = point[faces[f]], point[edges[e]]
    touching = (corner_points == ends[:, 0:1]).any(1) | (corner_points == ends[:, 1:2]).any(1)
    e, f = e[~touching], f[~touching]
    # Möller–Trumbore: the segment p0 + t (p1 − p0), 0 ≤ t ≤ 1, against the triangle
    p0, d = x[edges[e, 0]], x[edges[e, 1]] - x[edges[e, 0]]
    a, b, c = x[faces[f, 0]], x[faces[f, 1]], x[faces[f, 2]]
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.sum(e1 * h, 1)
    ok = np.abs(det) > 1e-300
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = inv * np.sum(s * h, 1)
    qv = np.cross(s, e1)
    v = inv * np.sum(d * qv, 1)
    t = inv * np.sum(e2 * qv, 1)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
    return np.stack([edges[e[hit], 0], edges[e[hit], 1], f[hit]], 1)
