"""Cloth meshes: flat pattern pieces as triangle meshes in material coordinates.

A `Cloth` is the flat pattern: particle material coordinates (u, v) in metres, triangles,
and the grain direction of each triangle. It is built on the host (NumPy) and is the one
source of truth from which the spring sets (`StretchShear`, `Bending`), particle areas and
edges are derived.
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np
from jaxtyping import Float, Int


class MeshError(ValueError):
    """A mesh that cannot be simulated (degenerate, non-manifold, malformed)."""


def unique_edges(faces: Int[np.ndarray, "F 3"]) -> Int[np.ndarray, "E 2"]:
    """The unique undirected edges (i < j) of a triangle list."""
    e = np.sort(np.asarray(faces)[:, [[1, 2], [2, 0], [0, 1]]].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0)


class Cloth(eqx.Module):
    """A flat pattern (one or several pieces) as a triangle mesh.

    Attributes:
        uv: (N, 2) material coordinates on the flat pattern, m.
        faces: (F, 3) vertex indices, counter-clockwise in (u, v).
        grain: (F,) angle of the warp direction in the (u, v) plane, radians (0: warp along u).
    """

    uv: Float[np.ndarray, "N 2"]
    faces: Int[np.ndarray, "F 3"]
    grain: Float[np.ndarray, " F"]

    def __init__(self, uv, faces, grain=0.0):
        uv = np.asarray(uv, dtype=np.float64)
        faces = np.asarray(faces)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise MeshError(f"uv must have shape (N, 2), got {uv.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
            raise MeshError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
        if not np.issubdtype(faces.dtype, np.integer):
            raise MeshError(f"faces must be integer indices, got dtype {faces.dtype}")
        if not np.all(np.isfinite(uv)):
            raise MeshError("uv contains NaN or infinite coordinates")
        if faces.min() < 0 or faces.max() >= len(uv):
            raise MeshError(f"faces index vertices outside 0..{len(uv) - 1}")
        faces = faces.astype(np.int32)
        grain = np.broadcast_to(np.asarray(grain, dtype=np.float64), (len(faces),)).copy()
        if not np.all(np.isfinite(grain)):
            raise MeshError("grain contains NaN or infinite angles")

        area2 = _signed_area2(uv, faces)
        scale = np.median(np.abs(area2)) if len(area2) else 0.0
        if not scale > 0 or np.any(np.abs(area2) <= 1e-10 * scale):
            bad = int(np.argmin(np.abs(area2)))
            raise MeshError(f"degenerate (zero-area) triangle {bad}: vertices {faces[bad].tolist()}")
        flip = area2 < 0
        faces[flip] = faces[flip][:, [0, 2, 1]]
        used = np.zeros(len(uv), bool)
        used[faces.ravel()] = True
        if not used.all():
            raise MeshError(f"{int((~used).sum())} vertices belong to no triangle")
        _check_manifold(faces)
        self.uv, self.faces, self.grain = uv, faces, grain

    @property
    def n_particles(self) -> int:
        return self.uv.shape[0]

    def face_areas(self) -> Float[np.ndarray, " F"]:
        """Rest area of each triangle, m²."""
        return 0.5 * _signed_area2(self.uv, self.faces)

    def vertex_areas(self) -> Float[np.ndarray, " N"]:
        """Lumped rest area of each particle (a third of each adjacent triangle), m²."""
        out = np.zeros(self.n_particles)
        np.add.at(out, self.faces.ravel(), np.repeat(self.face_areas() / 3.0, 3))
        return out

    def edges(self) -> Int[np.ndarray, "E 2"]:
        """Unique undirected edges (i < j)."""
        return unique_edges(self.faces)

    def boundary_loops(self) -> list[np.ndarray]:
        """Boundary vertex loops, each ordered counter-clockwise around its piece."""
        directed = self.faces[:, [[1, 2], [2, 0], [0, 1]]].reshape(-1, 2)
        key = np.minimum(directed[:, 0], directed[:, 1]) * self.n_particles + np.maximum(
            directed[:, 0], directed[:, 1]
        )
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        boundary = directed[counts[inverse] == 1]
        nxt = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist()))
        loops, seen = [], set()
        for start in boundary[:, 0].tolist():
            if start in seen:
                continue
            loop, v = [], start
            while v not in seen:
                seen.add(v)
                loop.append(v)
                v = nxt[v]
            loops.append(np.asarray(loop))
        return loops

    def edge_neighbours(self) -> Int[np.ndarray, "F 3 2"]:
        """For each face and local edge k (opposite vertex k): (neighbour face, its local
        index of the vertex opposite the shared edge), or (-1, -1) on the boundary."""
        return _edge_neighbours(self.faces, self.n_particles)

    def grain_coordinates(self) -> Float[np.ndarray, "F 3 2"]:
        """Each face's vertices in its grain frame: (warp, weft) coordinates, m."""
        c, s = np.cos(self.grain), np.sin(self.grain)
        p = self.uv[self.faces]
        return np.stack([c[:, None] * p[..., 0] + s[:, None] * p[..., 1],
                         -s[:, None] * p[..., 0] + c[:, None] * p[..., 1]], axis=-1)


def interpolation(cloth: Cloth, points: Float[np.ndarray, "M 2"]) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric interpolation from `cloth`'s particles to material points (M, 2).

    Returns (M, 3) particle indices and (M, 3) weights: a field f on the particles is
    f(points) = Σ_k weights[:, k] f[indices[:, k]]. Points outside the mesh (e.g. on a
    finer polygon of the same curved rim) extrapolate from the nearest triangle.
    """
    return barycentric(cloth.uv, cloth.faces, points)


def barycentric(uv: Float[np.ndarray, "N 2"], faces: Int[np.ndarray, "F 3"],
                points: Float[np.ndarray, "M 2"]) -> tuple[np.ndarray, np.ndarray]:
    """`interpolation` over the triangles `faces` of the particles `uv` only (any subset of
    a mesh's faces: the returned indices are into `uv`)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, float)
    faces = np.asarray(faces)
    tri = uv[faces]  # (F, 3, 2)
    k = min(12, len(faces))
    _, near = cKDTree(tri.mean(1)).query(points, k=k)
    near = near.reshape(len(points), k)
    a, b, c = (tri[near, i] for i in range(3))
    v0, v1, v2 = b - a, c - a, points[:, None, :] - a
    d00, d01, d11 = (v0 * v0).sum(-1), (v0 * v1).sum(-1), (v1 * v1).sum(-1)
    d20, d21 = (v2 * v0).sum(-1), (v2 * v1).sum(-1)
    den = d00 * d11 - d01 * d01
    l1, l2 = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    weights = np.stack([1 - l1 - l2, l1, l2], -1)  # (M, k, 3)
    best = np.argmax(weights.min(-1), axis=1)  # the containing triangle, or the least outside
    rows = np.arange(len(points))
    return faces[near[rows, best]], weights[rows, best]


def _signed_area2(uv, faces):
    p = uv[faces]
    a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def _edge_keys(faces, n):
    directed = faces[:, [[1, 2], [2, 0], [0, 1]]]  # (F, 3, 2), edge k opposite vertex k
    lo, hi = directed.min(-1), directed.max(-1)
    return lo.astype(np.int64) * n + hi


def _check_manifold(faces):
    keys = _edge_keys(faces, int(faces.max()) + 1).ravel()
    _, counts = np.unique(keys, return_counts=True)
    if counts.max() > 2:
        raise MeshError(f"non-manifold mesh: {int((counts > 2).sum())} edges shared by more than two triangles")


def _edge_neighbours(faces, n):
    keys = _edge_keys(faces, n).ravel()
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    out = -np.ones((faces.shape[0] * 3, 2), dtype=np.int32)
    same = np.nonzero(sk[1:] == sk[:-1])[0]
    a, b = order[same], order[same + 1]
    out[a] = np.stack([b // 3, b % 3], 1)
    out[b] = np.stack([a // 3, a % 3], 1)
    return out.reshape(-1, 3, 2)


# ------------------------------------------------------------------------------ builders
def grid(u: np.ndarray, v: np.ndarray, grain: float = 0.0) -> Cloth:
    """A rectangular pattern on the tensor grid u × v (1-D increasing coordinate arrays, m).

    Particle index is i * len(v) + j for (u[i], v[j]); each grid cell is split into two
    triangles by the same diagonal.
    """
    u, v = np.asarray(u, float), np.asarray(v, float)
    if u.ndim != 1 or v.ndim != 1 or len(u) < 2 or len(v) < 2:
        raise MeshError("grid needs at least two u and two v coordinates")
    if np.any(np.diff(u) <= 0) or np.any(np.diff(v) <= 0):
        raise MeshError("grid coordinates must be strictly increasing")
    U, V = np.meshgrid(u, v, indexing="ij")
    idx = np.arange(U.size).reshape(U.shape)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    return Cloth(np.stack([U.ravel(), V.ravel()], 1), faces, grain)


def rectangle(length: float, width: float, spacing: float, *, grain: float = 0.0) -> Cloth:
    """A length × width rectangle, u ∈ [0, length], v ∈ [0, width], about `spacing` apart."""
    _check_spacing(spacing, min(length, width))
    nu, nv = max(1, round(length / spacing)), max(1, round(width / spacing))
    return grid(np.linspace(0.0, length, nu + 1), np.linspace(0.0, width, nv + 1), grain)


def bias_rectangle(length: float, width: float, spacing: float, *, grain: float = -math.pi / 4) -> Cloth:
    """A length × width rectangle, u ∈ [0, length], v ∈ [0, width], meshed along threads
    that run at ±45° to its length: every interior edge but the cells' diagonals follows a
    warp or a weft thread, about `spacing` long.

    A bias specimen needs this: where threads much stiffer than the shear cross a mesh's
    edges, linear triangles lock (each triangle's two thread lengths over-constrain the
    net) and the specimen cannot shear as a pin-jointed net of threads does. On a
    thread-aligned mesh the threads' lengths are the edges' lengths, and the net's shear
    mode is free.

    The lattice points (i a, j b), i + j even (a = length / n_u, b = width / n_v with n_u,
    n_v even), are the thread crossings; each rhombus between four of them is split along
    the length into two triangles (half rhombi at the edges). Threads are at exactly ±45°
    to the lattice's edges when a = b, i.e. when length / width is a ratio of even
    numbers of cells (the standard 3:1 and 4:1 specimens).
    """
    _check_spacing(spacing, min(length, width))
    cell = spacing / math.sqrt(2.0)  # a thread edge spans one cell along u and one along v
    n_v = 2 * max(1, round(width / (2 * cell)))
    n_u = 2 * max(1, round(length / (width / n_v) / 2))
    I, J = np.meshgrid(np.arange(n_u + 1), np.arange(n_v + 1), indexing="ij")
    on = (I + J) % 2 == 0
    index = -np.ones(I.shape, np.int64)
    index[on] = np.arange(int(on.sum()))
    uv = np.stack([I[on] * (length / n_u), J[on] * (width / n_v)], 1)

    def at(i, j):
        inside = (i >= 0) & (i <= n_u) & (j >= 0) & (j <= n_v)
        return np.where(inside, index[np.clip(i, 0, n_u), np.clip(j, 0, n_v)], -1)

    ci, cj = I[~on], J[~on]  # rhombus centres
    left, right, down, up = at(ci - 1, cj), at(ci + 1, cj), at(ci, cj - 1), at(ci, cj + 1)
    # a full rhombus gives its two halves, split along u; one cut by an end of the
    # specimen (left or right corner missing) gives the half that is left
    whole = (left >= 0) & (right >= 0)
    faces = np.concatenate([np.stack((left, down, right), 1)[whole & (down >= 0)],
                            np.stack((left, right, up), 1)[whole & (up >= 0)],
                            np.stack((down, right, up), 1)[left < 0],
                            np.stack((left, down, up), 1)[right < 0]])
    return Cloth(uv, faces, grain)


def disc(radius: float, spacing: float, *, rings: tuple[float, ...] = (), rotation: float = 0.0,
         grain: float = 0.0) -> Cloth:
    """A disc of the given radius centred on the origin, about `spacing` between particles.

    The annulus between the outermost radius in `rings` (default radius / 2) and the rim is
    a structured polar grid: a fixed number of spokes, rings `spacing` apart, each cell
    split by the same diagonal. Cloth that bends and folds is meshed there: a smoothly
    varying structured grid keeps the bend stencils second-order accurate, where an
    irregular triangulation would not. Inside, rings about `spacing` apart are joined by a
    Delaunay triangulation (for a region that is held, e.g. under the Cusick top disc).
    Every radius in `rings` and the rim are rings of the mesh exactly. `rotation` turns the
    pattern (radians).
    """
    from scipy.spatial import Delaunay

    _check_spacing(spacing, radius)
    inner = [float(r) for r in rings if 0 < r < radius]
    start = max(inner) if inner else radius / 2
    if radius - start < spacing:
        raise MeshError(f"resolution {spacing} m is too coarse for the {radius - start:.4g} m wide rim band")
    n_rings = max(1, round((radius - start) / spacing))
    n_spokes = max(6, round(math.pi * (radius + start) / spacing))
    phi = rotation + np.arange(n_spokes) * 2 * math.pi / n_spokes
    radii = np.linspace(start, radius, n_rings + 1)
    polar = (radii[:, None, None] * np.stack([np.cos(phi), np.sin(phi)], -1)[None]).reshape(-1, 2)
    grid = np.arange(polar.shape[0]).reshape(n_rings + 1, n_spokes)
    a, b = grid[:-1], np.roll(grid[:-1], -1, axis=1)
    c, d = grid[1:], np.roll(grid[1:], -1, axis=1)
    band = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])

    # the held interior: rings down to the centre, Delaunay-joined to the first polar ring
    stops = sorted({0.0, start, *inner})
    points = [np.zeros((1, 2))]
    for r0, r1 in zip(stops[:-1], stops[1:]):
        n = max(1, round((r1 - r0) / (spacing * math.sqrt(3) / 2)))
        for k, r in enumerate(np.linspace(r0, r1, n + 1)[1:-1] if r1 == start else np.linspace(r0, r1, n + 1)[1:]):
            m = max(6, round(2 * math.pi * r / spacing))
            ang = rotation + (0.5 * (k % 2) + np.arange(m)) * 2 * math.pi / m
            points.append(r * np.stack([np.cos(ang), np.sin(ang)], 1))
    interior = np.concatenate(points)
    offset = len(polar)
    local = np.concatenate([polar[grid[0]], interior])
    tri = Delaunay(local).simplices
    tri = tri[np.abs(_signed_area2(local, tri)) > 1e-6 * spacing**2]
    index = np.concatenate([grid[0], offset + np.arange(len(interior))])
    uv = np.concatenate([polar, interior])
    return Cloth(uv, np.concatenate([band, index[tri]]), grain)


def from_trimesh(mesh, grain: float = 0.0) -> Cloth:
    """A Cloth from a flat `trimesh.Trimesh` lying in a plane z = const (its x, y become u, v)."""
    vertices = np.asarray(mesh.vertices, float)
    if vertices.shape[1] != 3:
        raise MeshError("trimesh vertices must be 3-D")
    if np.ptp(vertices[:, 2]) > 1e-9 * max(np.ptp(vertices[:, :2]), 1e-12):
        raise MeshError("the pattern mesh must be flat (all z equal): clothjax meshes the flat pattern")
    return Cloth(vertices[:, :2], np.asarray(mesh.faces), grain)


def _check_spacing(spacing, size):
    if not (np.isfinite(spacing) and spacing > 0):
        raise MeshError(f"resolution (particle spacing) must be a positive length in metres, got {spacing}")
    if not (np.isfinite(size) and size > 0):
        raise MeshError(f"pattern size must be a positive length in metres, got {size}")
    if spacing > size:
        raise MeshError(f"resolution {spacing} m is coarser than the pattern itself ({size} m)")


# ------------------------------------------------------------------------------ triangulation
def _points(points, name: str, closed: bool) -> np.ndarray:
    """A polygon (closed) or polyline of (u, v) points, checked."""
    what, least = ("polygon", 3) if closed else ("polyline", 2)
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < least:
        raise MeshError(f"{name} must be a {what} of at least {least} (u, v) points, shape (M, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise MeshError(f"{name} contains NaN or infinite coordinates")
    if closed and np.allclose(p[0], p[-1]):
        p = p[:-1]  # a closed polyline: the last point repeats the first
    return p


def _resample(points: np.ndarray, spacing: float, closed: bool) -> np.ndarray:
    """The polyline's corners plus points on each segment at most `spacing` apart."""
    ends = np.roll(points, -1, 0) if closed else points[1:]
    starts = points if closed else points[:-1]
    out = []
    for a, b in zip(starts, ends):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing - 1e-9)))
        out.append(a + (b - a) * (np.arange(n) / n)[:, None])
    if not closed:
        out.append(points[-1:])
    return np.concatenate(out)


def _self_intersection(p: np.ndarray) -> tuple[int, int] | None:
    """A pair of non-adjacent edges of the closed polygon p that cross, or None."""
    a, b = p, np.roll(p, -1, 0)
    d = b - a
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    # orientation tests of every edge pair (M² for the outlines of sewing patterns: small)
    o1 = cross(d[:, None], a[None] - a[:, None])
    o2 = cross(d[:, None], b[None] - a[:, None])
    o3 = cross(d[None], a[:, None] - a[None])
    o4 = cross(d[None], b[:, None] - a[None])
    tol = 1e-12 * np.max(np.abs(p)) ** 2
    hit = (o1 * o2 < -tol) & (o3 * o4 < -tol)
    m = len(p)
    i, j = np.nonzero(np.triu(hit, 2))
    keep = ~((i == 0) & (j == m - 1))
    return (int(i[keep][0]), int(j[keep][0])) if keep.any() else None


def triangulate(outline, spacing: float, *, holes=(), segments=(), points=None, grain: float = 0.0,
                min_angle: float = 30.0, keep_outline: bool = False, mirror: bool = False) -> Cloth:
    """A constrained quality triangulation of a flat pattern piece (Shewchuk's Triangle).

    Args:
        outline: (M, 2) the piece's outline in (u, v), m: a polygon (curved edges given as
            polylines), either orientation, not self-intersecting.
        spacing: target edge length, m; boundary and segments are split at most this far
            apart and triangles are at most an equilateral triangle of this side.
        holes: polygons (K, 2) cut out of the piece.
        segments: polylines (K, 2) inside the piece that must be edges of the mesh (a clamp
            line, a fold line, the legs of a dart).
        points: optional (P, 2) interior points to triangulate instead of Triangle's own
            (no refinement: the constrained Delaunay triangulation of the given points, e.g.
            jittered ones to test a scheme on irregular meshes).
        grain: warp direction in the (u, v) plane, radians.
        min_angle: smallest triangle angle Triangle guarantees, degrees (≤ 33).
        keep_outline: use the outline's points as given, without splitting its sides, and
            keep them as the first particles in order (a sewing pattern's stitched edges,
            sampled to match their partners). Triangle then cannot improve triangles at
            the outline, so its points should be about `spacing` apart.
        mirror: with `keep_outline` (and no holes, segments or points), if the outline is
            mirror-symmetric about a line through two of its points, triangulate one half
            and reflect it (`mirror_axis`), so the mesh is symmetric too: Triangle's own
            mesh of a symmetric outline is not, and the difference is a small sideways
            bias that a symmetric garment on a symmetric body turns about.

    Triangle is free for research and non-commercial use; commercial use needs a licence
    from its author (see the `triangle` package).
    """
    import triangle as tr

    outer = _points(outline, "outline", closed=True)
    size = float(np.max(np.ptp(outer, axis=0)))
    _check_spacing(spacing, size)
    if mirror and keep_outline and not holes and not segments and points is None:
        axis = mirror_axis(outer)
        if axis is not None:
            return _mirrored(outer, axis, spacing, grain, min_angle)
    loops = [outer] + [_points(h, f"hole {k}", closed=True) for k, h in enumerate(holes)]
    for k, loop in enumerate(loops):
        crossing = _self_intersection(loop)
        if crossing is not None:
            what = "outline" if k == 0 else f"hole {k - 1}"
            raise MeshError(f"the {what} intersects itself (edges {crossing[0]} and {crossing[1]})")
    vertices, edges = [], []
    offset = 0
    for k, loop in enumerate(loops):
        ring = loop if (keep_outline and k == 0) else _resample(loop, spacing, closed=True)
        vertices.append(ring)
        idx = offset + np.arange(len(ring))
        edges.append(np.stack([idx, np.roll(idx, -1)], 1))
        offset += len(ring)
    for k, line in enumerate(segments):
        line = _resample(_points(line, f"segment {k}", closed=False), spacing, closed=False)
        vertices.append(line)
        idx = offset + np.arange(len(line))
        edges.append(np.stack([idx[:-1], idx[1:]], 1))
        offset += len(line)
    vertices, edges = np.concatenate(vertices), np.concatenate(edges)
    # segments that start or end on the outline repeat its points: merge them (Triangle
    # crashes on duplicate vertices)
    from scipy.spatial import cKDTree

    tree = cKDTree(vertices)
    same = tree.query_pairs(1e-9 * size, output_type="ndarray")
    first = np.arange(len(vertices))
    for i, j in sorted(map(tuple, np.sort(same, 1)), key=lambda p: p[1]):
        first[j] = first[i]
    first = first[first]
    keep, remap = np.unique(first, return_inverse=True)
    vertices, edges = vertices[keep], remap[edges]
    edges = edges[edges[:, 0] != edges[:, 1]]
    if points is not None:
        inner = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(inner)):
            raise MeshError("points contain NaN or infinite coordinates")
        near, _ = cKDTree(vertices).query(inner)
        vertices = np.concatenate([vertices, inner[near > 0.5 * spacing]])  # no slivers at the boundary
    data = {"vertices": vertices, "segments": edges}
    hole_points = [_interior_point(h) for h in loops[1:]]
    if hole_points:
        data["holes"] = np.asarray(hole_points)
    if points is None:
        max_area = math.sqrt(3) / 4 * (1.25 * spacing) ** 2  # refinement stops at ~0.8 of that side
        options = f"pq{float(min_angle):.4f}a{max_area:.15f}"  # Triangle reads no exponents
    else:
        options = "p"
    if keep_outline:
        options += "Y"  # no Steiner points on the segments
    result = tr.triangulate(data, options + "Q")
    if "triangles" not in result or len(result["triangles"]) == 0:
        raise MeshError("the outline encloses no area to triangulate")
    uv, faces = result["vertices"], result["triangles"]
    used = np.unique(faces)  # Triangle may drop given points outside the outline
    remap = -np.ones(len(uv), np.int64)
    remap[used] = np.arange(len(used))
    return Cloth(uv[used], remap[faces], grain)


def mirror_axis(ring: Float[np.ndarray, "M 2"], rtol: float = 1e-7) -> tuple[int, int, int] | None:
    """How a closed polygon (M, 2) is its own mirror image, if it is, by a reflection that
    maps point i to point (c − i) mod M and keeps two of its points, a and b, on the axis
    (the polygon crosses its axis there and nowhere else): (c, a, b), or None.

    Points match within `rtol` × the polygon's size."""
    ring = np.asarray(ring, float)
    m = len(ring)
    tol = rtol * float(np.max(np.ptp(ring, axis=0)))
    i = np.arange(m)
    for c in range(m):
        fixed = i[(2 * i - c) % m == 0]
        if len(fixed) != 2:  # the axis crosses a side between two points
            continue
        a, b = int(fixed[0]), int(fixed[1])
        if np.linalg.norm(ring[b] - ring[a]) <= tol or _isometry(ring[(c - i) % m], ring, -1, tol) is None:
            continue
        d, o = ring[b] - ring[a], ring - ring[a]
        side = (d[0] * o[:, 1] - d[1] * o[:, 0]) / np.linalg.norm(d)
        chain = (a + np.arange(1, (b - a) % m)) % m  # from a to b, both left out
        if len(chain) and (np.all(side[chain] > tol) or np.all(side[chain] < -tol)):
            return c, a, b
    return None


def _isometry(a: np.ndarray, b: np.ndarray, sense: int, tol: float):
    """The rotation (`sense` 1) or reflection (−1) R and the centroids (ca, cb) that take
    points a (M, 2) onto b point for point, b ≈ (a − ca) Rᵀ + cb within `tol`; or None."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    turn = (u @ np.diag([1.0, float(sense) * np.sign(np.linalg.det(u @ vt))]) @ vt).T
    if np.max(np.abs((a - ca) @ turn.T + cb - b)) > tol:
        return None
    return turn, ca, cb


def _mirrored(ring: np.ndarray, axis: tuple[int, int, int], spacing: float, grain: float,
              min_angle: float) -> Cloth:
    """`triangulate` with `keep_outline` of a mirror-symmetric outline (`mirror_axis`):
    the half from point a round to b, closed along the axis by points about `spacing`
    apart, is triangulated and reflected. The outline's points come first, in order, then
    the axis's, then each half's inner points."""
    c, a, b = axis
    m = len(ring)
    chain = (a + np.arange((b - a) % m + 1)) % m  # a … b
    n = segment_count(float(np.linalg.norm(ring[a] - ring[b])), spacing)
    across = ring[b] + (ring[a] - ring[b]) * (np.arange(1, n) / n)[:, None]  # b → a, ends left out
    half = triangulate(np.concatenate([ring[chain], across]), spacing, grain=grain, min_angle=min_angle,
                       keep_outline=True)
    k, inner = len(chain), half.n_particles - len(chain) - len(across)
    # the half's particles: its outline (chain, then the axis), then its inner points
    normal = ring[a] - ring[b]
    normal = np.array([-normal[1], normal[0]]) / np.linalg.norm(normal)
    uv_inner = np.asarray(half.uv)[k + len(across):]
    reflected = uv_inner - 2.0 * ((uv_inner - ring[a]) @ normal)[:, None] * normal
    axis_ids = m + np.arange(len(across))
    first = m + len(across)
    this = np.concatenate([chain, axis_ids, first + np.arange(inner)])
    other = np.concatenate([(c - chain) % m, axis_ids, first + inner + np.arange(inner)])
    faces = np.asarray(half.faces)
    uv = np.concatenate([ring, across, uv_inner, reflected])
    # the reflected faces turn clockwise: `Cloth` turns them back
    return Cloth(uv, np.concatenate([this[faces], other[faces]]), grain)


def congruent_mesh(cloth: Cloth, n_outline: int, outline: Float[np.ndarray, "M 2"], *,
                   grain: float | None = None, rtol: float = 1e-7) -> Cloth | None:
    """`cloth`, whose first `n_outline` particles are its outline in order (`triangulate`
    with `keep_outline`), moved onto `outline` (M, 2) if that is the same shape turned,
    shifted or mirrored, point for point (within `rtol` × its size): the new outline's
    points first, in its order, then the old inner points carried along, with `grain`
    (rad; default `cloth`'s); or None.

    Two congruent panels (a left and a right sleeve) meshed this way are meshed alike,
    which Triangle does not promise: its mesh of a moved outline is not the moved mesh."""
    a, b = np.asarray(cloth.uv, float)[:n_outline], np.asarray(outline, float)
    m = len(a)
    if len(b) != m:
        return None
    tol = rtol * float(np.max(np.ptp(b, axis=0)))
    i = np.arange(m)
    side_a = np.linalg.norm(np.roll(a, -1, 0) - a, axis=1)  # a_j → a_j+1
    side_b = np.linalg.norm(np.roll(b, -1, 0) - b, axis=1)
    for sense in (1, -1):  # −1: the outline runs the other way round, so it is a mirror image
        for c in range(m):
            order = (c + sense * i) % m  # b_i is the image of a_order[i]
            sides = side_a[order] if sense == 1 else side_a[(order - 1) % m]
            if np.max(np.abs(sides - side_b)) > tol:
                continue
            moved = _isometry(a[order], b, sense, tol)
            if moved is None:
                continue
            turn, ca, cb = moved
            ids = np.empty(cloth.n_particles, int)
            ids[order] = i
            ids[m:] = np.arange(m, cloth.n_particles)
            inner = (np.asarray(cloth.uv, float)[m:] - ca) @ turn.T + cb
            # a mirrored face turns clockwise: `Cloth` turns it back
            return Cloth(np.concatenate([b, inner]), ids[np.asarray(cloth.faces)],
                         cloth.grain if grain is None else grain)
    return None


def segment_count(length: float, spacing: float) -> int:
    """How many equal parts, at least one, split `length` m into parts at most `spacing` m."""
    return max(1, int(math.ceil(length / spacing - 1e-9)))


def _interior_point(polygon: np.ndarray) -> np.ndarray:
    """A point strictly inside a simple polygon (for Triangle's hole markers)."""
    import triangle as tr

    n = len(polygon)
    t = tr.triangulate({"vertices": polygon, "segments": np.stack([np.arange(n), np.roll(np.arange(n), -1)], 1)}, "pQ")
    tri = t["vertices"][t["triangles"]]
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return tri[int(np.argmax(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])))].mean(0)


def jittered_points(lower, upper, spacing: float, jitter: float = 0.3, seed: int = 0) -> np.ndarray:
    """Points of a square lattice of `spacing` over the box [lower, upper] (2-vectors, m),
    each moved by a uniform random offset of up to ±jitter × spacing per coordinate:
    interior points for an irregular `triangulate` mesh (points within half a spacing of
    the box's edges are dropped, the outline's own points take their place)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    n = np.maximum(1, np.round((upper - lower) / spacing)).astype(int)
    u = lower[0] + (np.arange(1, n[0]) + 0.0) * (upper[0] - lower[0]) / n[0]
    v = lower[1] + (np.arange(1, n[1]) + 0.0) * (upper[1] - lower[1]) / n[1]
    p = np.stack(np.meshgrid(u, v, indexing="ij"), -1).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    return p + rng.uniform(-jitter, jitter, p.shape) * spacing
