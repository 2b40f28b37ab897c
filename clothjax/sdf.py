"""Signed distances to a closed triangle mesh, sampled on a grid (host-side numpy).

Used to turn a body mesh into a collider (`contact.GridSDF`). The distance of a point is
the exact distance to its nearest triangle among the `candidates` whose centroids are
nearest to it (a k-d tree); the sign comes from the parity of the crossings of a vertical
ray through the mesh (inside: an odd number of triangles above the point), computed once
per grid column. trimesh's own signed distance needs rtree and takes ~0.5 ms per point
(measured: a 2,048-face capsule); this takes ~50 µs per point near the surface and a k-d
tree query farther out (a 47³ grid around a 20,480-face sphere: 4.5 s).
"""

from __future__ import annotations

import numpy as np


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(M, 3) closest point to p on the triangle (a, b, c), all (M, 3) (Ericson's regions)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    tiny = 1e-300
    out = np.empty_like(p)
    done = np.zeros(len(p), bool)

    def put(mask, value):
        nonlocal done
        m = mask & ~done
        out[m] = value[m] if value.ndim == 2 else value
        done |= m

    put((d1 <= 0) & (d2 <= 0), a)
    put((d3 >= 0) & (d4 <= d3), b)
    put((d6 >= 0) & (d5 <= d6), c)
    v = d1 / np.where(np.abs(d1 - d3) > tiny, d1 - d3, tiny)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + v[:, None] * ab)
    w = d2 / np.where(np.abs(d2 - d6) > tiny, d2 - d6, tiny)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + w[:, None] * ac)
    w = (d4 - d3) / np.where(np.abs((d4 - d3) + (d5 - d6)) > tiny, (d4 - d3) + (d5 - d6), tiny)
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + w[:, None] * (c - b))
    den = va + vb + vc
    den = np.where(np.abs(den) > tiny, den, tiny)
    put(np.ones(len(p), bool), a + (vb / den)[:, None] * ab + (vc / den)[:, None] * ac)
    return out


def unsigned_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, candidates: int = 24,
                      chunk: int = 20000) -> np.ndarray:
    """(M,) distance of each point to the mesh, m (nearest of `candidates` triangles)."""
    from scipy.spatial import cKDTree

    tri = vertices[faces]
    k = min(candidates, len(faces))
    tree = cKDTree(tri.mean(1))
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk]
        _, near = tree.query(p, k=k)
        near = near.reshape(len(p), k)
        q = np.repeat(p, k, axis=0)
        t = tri[near.reshape(-1)]
        closest = closest_points_on_triangles(q, t[:, 0], t[:, 1], t[:, 2])
        out[s:s + chunk] = np.linalg.norm(closest - q, axis=1).reshape(len(p), k).min(1)
    return out


def inside_by_ray_parity(vertices: np.ndarray, faces: np.ndarray, x: np.ndarray, y: np.ndarray,
                         z: np.ndarray) -> np.ndarray:
    """(nx, ny, nz) whether each grid point (x[i], y[j], z[k]) is inside the closed mesh:
    the vertical ray up from it crosses the surface an odd number of times."""
    # a column off the grid by a hair, so that no ray passes exactly through an edge or vertex
    cx, cy = np.meshgrid(x + 1.234567e-9, y - 2.345678e-9, indexing="ij")
    tri = vertices[faces]
    inside = np.zeros((len(x), len(y), len(z)), bool)
    lo, hi = tri[:, :, :2].min(1), tri[:, :, :2].max(1)
    # bin the triangles by the columns their xy bounding boxes cover
    ix0, ix1 = np.searchsorted(x, lo[:, 0]), np.searchsorted(x, hi[:, 0], side="right")
    iy0, iy1 = np.searchsorted(y, lo[:, 1]), np.searchsorted(y, hi[:, 1], side="right")
    cols_t, cols_i, cols_j = [], [], []
    for f in range(len(faces)):
        ii, jj = np.meshgrid(np.arange(ix0[f], ix1[f]), np.arange(iy0[f], iy1[f]), indexing="ij")
        cols_t.append(np.full(ii.size, f))
        cols_i.append(ii.ravel())
        cols_j.append(jj.ravel())
    f, i, j = (np.concatenate(a).astype(np.int64) for a in (cols_t, cols_i, cols_j))
    if len(f) == 0:
        return inside
    # where the vertical line through (x_i, y_j) meets the triangle's plane, if within it
    t = tri[f]
    px, py = cx[i, j], cy[i, j]
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-300
    det = np.where(ok, det, 1.0)
    l1 = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (py - a[:, 1])) / det
    l2 = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    hit = ok & (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
    zhit = (a[:, 2] + l1 * (b[:, 2] - a[:, 2]) + l2 * (c[:, 2] - a[:, 2]))[hit]
    col = (i * len(y) + j)[hit]
    # for each grid point: the number of crossings above it in its column
    order = np.lexsort((zhit, col))
    col, zhit = col[order], zhit[order]
    starts = np.searchsorted(col, np.arange(len(x) * len(y)))
    ends = np.searchsorted(col, np.arange(len(x) * len(y)), side="right")
    for c_index in np.nonzero(ends > starts)[0]:
        zs = zhit[starts[c_index]:ends[c_index]]
        above = len(zs) - np.searchsorted(zs, z, side="right")
        inside[c_index // len(y), c_index % len(y)] = above % 2 == 1
    return inside


def signed_distance_grid(vertices: np.ndarray, faces: np.ndarray, spacing: float, padding: float,
                         band: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's signed distance (m, negative inside) on a grid of `spacing` (m) covering its
    bounding box plus `padding` (m): (origin (3,), values (nx, ny, nz)).

    Exact within `band` (m, default `padding`) of the surface, plus the few cells an
    interpolation there reads; farther out, the distance to the nearest triangle centroid
    (too large by at most a triangle's size: only the sign matters there)."""
    from scipy.spatial import cKDTree

    lo = vertices.min(0) - padding
    hi = vertices.max(0) + padding
    n = np.maximum(2, np.ceil((hi - lo) / spacing).astype(int) + 1)
    axes = [lo[d] + spacing * np.arange(n[d]) for d in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    tri = vertices[faces]
    centroids = tri.mean(1)
    reach = np.max(np.linalg.norm(tri - centroids[:, None], axis=-1))
    distance, _ = cKDTree(centroids).query(grid)
    near = distance < (padding if band is None else band) + 3 * spacing + reach
    distance[near] = unsigned_distance(vertices, faces, grid[near])
    distance = distance.reshape(n)
    inside = inside_by_ray_parity(vertices, faces, *axes)
    return lo, np.where(inside, -distance, distance)


# The six tetrahedra of Kuhn's split of a cube (corner c = i + 2j + 4k): one per order in
# which the path from corner 0 to corner 7 takes the three axes. Neighbouring cubes split
# their shared faces alike, so the surface is closed.
_KUHN = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]])


def isosurface(values: np.ndarray, origin: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero set of a signed distance sampled on a grid (negative inside), as a closed
    triangle mesh: (vertices (V, 3) m, faces (F, 3), outward by the right-hand rule).

    Marching tetrahedra (Kuhn's six per cell): no ambiguous cases, so the surface is
    watertight wherever the zero set stays inside the grid; vertices shared by
    neighbouring cells are one vertex."""
    v = np.asarray(values, dtype=np.float64)
    n = np.array(v.shape)
    inside = v < 0
    cell = np.stack(np.meshgrid(*[np.arange(k - 1) for k in n], indexing="ij"), -1).reshape(-1, 3)
    corners = cell[:, None, :] + np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)])  # (C, 8, 3)
    flat = np.ravel_multi_index(tuple(corners.transpose(2, 0, 1)), n)  # (C, 8) grid indices
    mixed = inside.reshape(-1)[flat].any(1) & ~inside.reshape(-1)[flat].all(1)
    tets = flat[mixed][:, _KUHN].reshape(-1, 4)  # (T, 4) grid indices
    s = inside.reshape(-1)[tets]
    count = s.sum(1)
    tets, s, count = tets[(count > 0) & (count < 4)], s[(count > 0) & (count < 4)], count[(count > 0) & (count < 4)]
    # put the inside corners first: order by (inside desc), stable
    order = np.argsort(~s, axis=1, kind="stable")
    t = np.take_along_axis(tets, order, 1)

    faces = []
    # one inside corner: a triangle on its three edges; three inside: on the outside corner's
    one = count == 1
    faces.append(np.stack([np.stack([t[one, 0], t[one, k]], 1) for k in (1, 2, 3)], 1))
    three = count == 3
    faces.append(np.stack([np.stack([t[three, k], t[three, 3]], 1) for k in (0, 1, 2)], 1))
    # two inside corners (0, 1), two outside (2, 3): a quad 0–2, 0–3, 1–3, 1–2 split in two
    two = count == 2
    quad = np.stack([np.stack([t[two, a], t[two, b]], 1) for a, b in ((0, 2), (0, 3), (1, 3), (1, 2))], 1)
    faces.append(quad[:, [0, 1, 2]])
    faces.append(quad[:, [0, 2, 3]])
    tri_edges = np.concatenate(faces)  # (F, 3, 2): each face vertex on a grid edge (inside, outside)
    # one vertex per grid edge
    keys = tri_edges[..., 0].astype(np.int64) * v.size + tri_edges[..., 1]
    unique, index = np.unique(keys.reshape(-1), return_inverse=True)
    a, b = unique // v.size, unique % v.size
    va, vb = v.reshape(-1)[a], v.reshape(-1)[b]
    # va < 0 ≤ vb: the zero crossing on the edge, kept off the grid points so that no
    # triangle collapses (a zero-area face would be dropped by mesh tools, opening a hole)
    w = np.clip(va / (va - vb), 1e-3, 1 - 1e-3)
    pa = np.stack(np.unravel_index(a, n), 1).astype(np.float64)
    pb = np.stack(np.unravel_index(b, n), 1).astype(np.float64)
    vertices = np.asarray(origin, dtype=np.float64) + spacing * (pa + w[:, None] * (pb - pa))
    f = index.reshape(-1, 3)
    # orient outward: the normal along the edges' inside → outside direction
    p = vertices[f]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    outward = (pb - pa)[index.reshape(-1, 3)[:, 0]]
    flip = np.einsum("ij,ij->i", normal, outward) < 0
    f[flip] = f[flip][:, ::-1]
    return vertices, f
