"""Bending on any triangulation: curvature from recovered gradients, with an edge consistency term.

The bending energy of an orthotropic plate (Poisson ratio 0, Huber's twist rigidity) is

    E = ½ ∫ (B_w κ_ww² + 2√(B_w B_f) κ_wf² + B_f κ_ff²) dA,

with κ the second derivatives of the positions x(w, f) in the grain frame (warp w, weft f),
summed over the three coordinates of x: for an isometric bending, the curvature tensor of
the surface. It is discretised in three steps, each linear in the positions, so the energy
is quadratic (a constant Hessian) and is zero for every flat state, invariant under rigid
motions and independent of the particle order:

1. **Gradient recovery** (after Zhang and Naga's polynomial-preserving recovery, PPR): at
   every particle the gradient ∇x is that of the least-squares quadratic through the
   particle and its one-ring (its two-ring where the one-ring has fewer than seven points
   or is badly shaped, e.g. on a free edge), exact for quadratics on any triangulation. At
   a clamp (a held particle next to held triangles) the gradient is the clamp's own (the
   mean gradient of the held triangles touching it): the clamped edge takes the clamp's
   slope.
2. **Curvature per triangle**: the gradient of the linear interpolant of the recovered
   gradients (symmetrised), turned into the triangle's grain frame, integrated with the
   triangle's rest area. It is consistent on irregular meshes (a C⁰ Hessian-recovery plate
   in the sense of Guo, Zhang and Zou, J. Sci. Comput. 2018).
3. **Edge consistency**: the recovered gradients alone cannot see a field that alternates
   from particle to particle (central differences are blind to it), so the cloth could
   crease at no cost. Along each edge ij the trapezoidal rule x_j − x_i = ½(∇x_i + ∇x_j)·(p_j
   − p_i) is exact for quadratics; its residual r over |p_j − p_i|² is penalised with the
   edge's share of the area and the strip rigidity along the edge,
   ½ β B(α) r²/|e|⁴ A_e. The term is of higher order for smooth fields (the scheme stays
   second-order) and stiff for particle-scale creases. β = 10 was chosen where the
   cantilever's error constant is smallest on grids and on Delaunay meshes alike
   (`experiments/bending_convergence.py`); the order does not depend on it.

Free edges need nothing: the moment-free condition is the natural condition of the energy.

Measured on the cantilever against the exact heavy elastica, Γ = 2…30: second-order
convergence on grids and on jittered Delaunay meshes (see `experiments/bending_convergence.py`).
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Bool, Float, Int

from .compiled import to_device
from .elements import AbstractElements
from .fabric import Fabric
from .mesh import Cloth, MeshError

EDGE_CONSISTENCY = 10.0
"""β, the weight of the edge consistency term (dimensionless)."""

_MIN_PATCH = 7  # points (with the centre) for a well-posed quadratic fit


def _face_gradients(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 2) gradients of the three barycentric functions of each triangle, 1/m."""
    p = uv[faces]
    d = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], -1)  # (F, 2, 2), columns
    inv = np.linalg.inv(d)  # rows: gradients of λ₁, λ₂
    return np.stack([-inv[:, 0] - inv[:, 1], inv[:, 0], inv[:, 1]], 1)


def _rows_of(csr: sp.csr_matrix, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The column indices of the given rows of a CSR pattern, padded with −1: (V, P)."""
    counts = np.diff(csr.indptr)[vertices]
    width = int(counts.max(initial=1))
    out = -np.ones((len(vertices), width), np.int64)
    mask = np.arange(width)[None] < counts[:, None]
    starts = csr.indptr[vertices]
    out[mask] = csr.indices[(starts[:, None] + np.arange(width)[None])[mask]]
    return out, counts


def _patch_fits(uv: np.ndarray, centres: np.ndarray, patches: np.ndarray):
    """Least-squares quadratic fits on padded patches (V, P) (−1 = no point).

    Returns the gradient weights (V, 2, P) (∇q at the centre from the patch values, 1/m)
    and the condition number of each fit's normal equations."""
    valid = patches >= 0
    pts = uv[np.where(valid, patches, 0)] - uv[centres][:, None]
    ell = np.sqrt(np.sum(np.where(valid[..., None], pts**2, 0.0), (1, 2)) / np.maximum(valid.sum(1) - 1, 1))
    d = pts / ell[:, None, None]
    du, dv = d[..., 0], d[..., 1]
    basis = np.stack([np.ones_like(du), du, dv, 0.5 * du**2, du * dv, 0.5 * dv**2], -1) * valid[..., None]
    normal = np.einsum("vpi,vpj->vij", basis, basis)
    cond = np.linalg.cond(normal)
    ok = cond < 1e8
    safe = np.where(ok[:, None, None], normal, np.eye(6))
    coef = np.linalg.solve(safe, np.swapaxes(basis, 1, 2))  # (V, 6, P)
    return coef[:, 1:3] / ell[:, None, None], cond


def gradient_recovery(cloth: Cloth, held: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """The recovered-gradient operator: a sparse (2N, N) matrix G with (G y)[2i + a] =
    ∂y/∂(u, v)_a at particle i for any particle field y (rows of particles that touch no
    moving triangle are empty), and the mask of active faces (F,) (with a free vertex).

    Raises `MeshError` naming a particle whose neighbourhood admits no quadratic fit."""
    faces, uv, n = cloth.faces, cloth.uv, cloth.n_particles
    face_held = held[faces].all(1)
    active = ~face_held
    in_active = np.zeros(n, bool)
    in_active[faces[active].ravel()] = True
    in_held_face = np.zeros(n, bool)
    in_held_face[faces[face_held].ravel()] = True
    clamp = held & in_active & in_held_face
    rows, cols, vals = [], [], []

    # clamps: the mean gradient of the held triangles at each clamp particle
    hf = faces[face_held]
    if len(hf):
        g = _face_gradients(uv, hf)  # (H, 3, 2)
        at = clamp[hf]  # (H, 3): which corners are clamp particles
        count = np.zeros(n)
        np.add.at(count, hf[at], 1.0)
        f_idx, corner = np.nonzero(at)
        vertex = hf[f_idx, corner]
        for comp in range(2):
            rows.append(np.repeat(2 * vertex + comp, 3))
            cols.append(hf[f_idx].ravel())
            vals.append((g[f_idx, :, comp] / count[vertex][:, None]).ravel())

    # everywhere else: least-squares quadratics on the one-ring over the moving triangles
    af = faces[active]
    e = af[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    graph = ((graph + graph.T + sp.identity(n, format="csr")) > 0).astype(np.int32).tocsr()
    fit = np.nonzero(in_active & ~clamp)[0]
    ring, count = _rows_of(graph, fit)
    small = count < _MIN_PATCH
    cond = np.full(len(fit), np.inf)
    if (~small).any():
        w1, c1 = _patch_fits(uv, fit[~small], ring[~small])
        cond[~small] = c1
    # Where the one-ring cannot carry a quadratic (too few or nearly collinear points: the
    # corners and thin strips of a coarse mesh), fit over the two-ring, and where that
    # fails too (a sliver of a panel between a dart and an armhole, 3 cm apart), the three-ring.
    levels = [(np.arange(len(fit)), ring, None, cond)]
    wider, reach = graph, small | ~(cond < 1e8)
    for _ in range(2):
        if not reach.any():
            break
        wider = (wider @ graph).astype(bool).tocsr()
        which = np.nonzero(reach)[0]
        ring_k, _ = _rows_of(wider, fit[which])
        w_k, c_k = _patch_fits(uv, fit[which], ring_k)
        levels.append((which, ring_k, w_k, c_k))
        reach = np.zeros(len(fit), bool)
        reach[which[~(c_k < 1e8)]] = True
    if reach.any():
        bad = int(fit[np.nonzero(reach)[0][0]])
        raise MeshError(f"degenerate bending stencil at particle {bad} (badly shaped or folded mesh)")
    width = max(level[1].shape[1] for level in levels)
    patches = -np.ones((len(fit), width), np.int64)
    weights = np.zeros((len(fit), 2, width))
    patches[:, : ring.shape[1]] = ring
    one = ~(small | ~(cond < 1e8))
    if one.any():
        weights[one, :, : ring.shape[1]] = w1[one[~small]]
    for which, ring_k, w_k, c_k in levels[1:]:
        ok = which[c_k < 1e8]  # set here; wider levels overwrite the ones that failed
        patches[ok] = -1
        patches[ok, : ring_k.shape[1]] = ring_k[c_k < 1e8]
        weights[ok] = 0.0
        weights[ok, :, : ring_k.shape[1]] = w_k[c_k < 1e8]
    valid = patches >= 0
    for comp in range(2):
        rows.append(np.broadcast_to(2 * fit[:, None] + comp, patches.shape)[valid])
        cols.append(patches[valid])
        vals.append(weights[:, comp][valid])
    g = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * n, n))
    return g, active


def _pad(matrix: sp.csr_matrix, rows_per: int) -> tuple[np.ndarray, np.ndarray]:
    """Group the rows of a sparse matrix into elements of `rows_per` rows and pad each
    element's columns: (E, k) particle indices and (E, rows_per, k) weights."""
    coo = matrix.tocoo()
    element = coo.row // rows_per
    n_el = matrix.shape[0] // rows_per
    key = element.astype(np.int64) * matrix.shape[1] + coo.col
    unique, position = np.unique(key, return_inverse=True)
    el_of = unique // matrix.shape[1]
    first = np.searchsorted(el_of, np.arange(n_el))
    slot = np.arange(len(unique)) - first[el_of]
    k = int(slot.max(initial=0)) + 1
    index = np.zeros((n_el, k), np.int64)
    index[:] = -1
    index[el_of, slot] = unique % matrix.shape[1]
    empty = index < 0
    index = np.where(empty, np.max(index, 1, keepdims=True), index)  # padding: any member, weight 0
    weights = np.zeros((n_el, rows_per, k))
    np.add.at(weights, (element, coo.row % rows_per, slot[position]), coo.data)
    return index, weights


class AbstractBending(AbstractElements):
    """A bending energy, quadratic in the positions: its Hessian H ⊗ I₃ is constant, given
    as the values of H on particle pairs (both orders and the diagonal; duplicates add)."""

    @staticmethod
    def curvature_weights(fabric: Fabric) -> Float[Array, "3"]:
        """Rigidities of (κ_ww, κ_wf, κ_ff): B_w, 2√(B_w B_f), B_f, N·m."""
        bw, bf = fabric.bend[..., 0], fabric.bend[..., 1]
        return jnp.stack([bw, 2.0 * jnp.sqrt(bw * bf), bf], -1)

    @abc.abstractmethod
    def _element_energies(self, xe: Float[Array, "E k 3"], fabric: Fabric) -> Float[Array, " E"]:
        """Energy of every element, J, from the positions of their stencils (E, k, 3), m."""

    def local_energy(self, x, fabric):
        one = jax.tree.map(lambda leaf: leaf[None], self)
        return one._element_energies(x[None], fabric)[0]

    def energies(self, x, fabric):
        return self._element_energies(x[self.index], fabric)

    def energy(self, x, fabric):
        return jnp.sum(self.energies(x, fabric))

    @abc.abstractmethod
    def hessian_pairs(self, n_particles: int) -> Int[np.ndarray, "M 2"]:
        """The particle pairs (i, j) of the Hessian's entries (host)."""

    @abc.abstractmethod
    def hessian_values(self, fabric: Fabric) -> Float[Array, " M"]:
        """H[i, j] for each of `hessian_pairs`, N/m."""

    @abc.abstractmethod
    def abs_row_sums(self, fabric: Fabric, n_particles: int) -> Float[Array, " N"]:
        """Σ_j |H_ij| for every particle i, or a bound on it, N/m: for Gershgorin bounds
        without the assembled Hessian."""

    @classmethod
    @abc.abstractmethod
    def build(cls, cloth: Cloth, held: np.ndarray) -> "AbstractBending":
        """The bending elements of `cloth` with the particles `held` (N,) fixed."""


class Bending(AbstractBending):
    """Bending energy on any triangulation (see the module docstring).

    Each element is either a triangle (its three curvature components in its grain frame)
    or an edge (the consistency residual, in row 0). Element e contributes

        ½ A_e Σ_r (rigidity[e, r] · w) (stencil[e, r] · x_e)²,  w = (B_w, 2√(B_w B_f), B_f),

    so the energy is quadratic in the positions, with a Hessian Σ_a w_a Q_a ⊗ I₃ of three
    constant sparse matrices (`stiffness_parts`).

    Attributes:
        index: (E, k) particles of each element's stencil (padded with weight-0 members).
        stencil: (E, 3, k) weights giving curvatures (1/m²) from the stencil's positions.
        rigidity: (E, 3, 3) row r's rigidity as a combination of w (dimensionless).
        area: (E,) rest area the element integrates over, m².
        rows: (N, w) the particles in each particle's row of the Hessian (padded with the
            particle itself).
        row_parts: (3, N, w) the values of Q_a on those entries (0 on padding), 1/m².

    The gradient of the energy is H x on these rows (`_bending_energy`), the same as the
    elements' (`rows` and `row_parts` are their Hessian: change them together).
    """

    index: Int[Array, "E k"]
    stencil: Float[Array, "E 3 k"]
    rigidity: Float[Array, "E 3 3"]
    area: Float[Array, " E"]
    rows: Int[Array, "N w"]
    row_parts: Float[Array, "3 N w"]

    def _element_energies(self, xe: Float[Array, "E k 3"], fabric: Fabric) -> Float[Array, " E"]:
        return _element_energies(xe, self.curvature_weights(fabric), self.stencil, self.rigidity, self.area)

    def energy(self, x, fabric):
        return _bending_energy(x, self.curvature_weights(fabric), self.stencil, self.rigidity, self.area,
                               self.index, self.rows, self.row_parts)

    def hessian_pairs(self, n_particles: int) -> np.ndarray:
        rows = np.asarray(self.rows)
        return np.stack([np.repeat(np.arange(rows.shape[0]), rows.shape[1]), rows.ravel()], 1)

    def hessian_values(self, fabric: Fabric) -> Float[Array, " M"]:
        return jnp.einsum("a,anw->nw", self.curvature_weights(fabric), self.row_parts).ravel()

    def abs_row_sums(self, fabric, n_particles):
        return jnp.sum(jnp.abs(jnp.einsum("a,anw->nw", self.curvature_weights(fabric), self.row_parts)), 1)

    def stiffness_parts(self, n_particles: int) -> tuple[np.ndarray, np.ndarray]:
        """The Hessian's constant parts on the host: particle pairs (M, 2) (both orders and
        the diagonal) and values (3, M) with Hessian[i, j] = Σ_a w_a values[a] (times I₃)."""
        index = np.asarray(self.index)
        stencil, rigidity, area = (np.asarray(a) for a in (self.stencil, self.rigidity, self.area))
        E, k = index.shape
        rows = np.repeat(np.arange(E), k)
        parts = []
        for a in range(3):
            q = None
            for r in range(3):
                c = area * rigidity[:, r, a]
                if not np.any(c):
                    continue
                s = sp.csr_matrix((stencil[:, r].ravel(), (rows, index.ravel())), shape=(E, n_particles))
                term = (s.T @ sp.diags(c) @ s).tocsr()
                q = term if q is None else q + term
            parts.append(q)
        return _pairs_and_values(parts)

    @classmethod
    def build(cls, cloth: Cloth, held: np.ndarray, edge_consistency: float = EDGE_CONSISTENCY) -> "Bending":
        """The bending elements of `cloth` with the particles `held` (N,) fixed."""
        held = np.asarray(held, bool)
        g, active = gradient_recovery(cloth, held)
        faces, uv, n = cloth.faces, cloth.uv, cloth.n_particles
        keep = np.nonzero(active)[0]
        tri = faces[keep]
        grad = _face_gradients(uv, tri)  # (E, 3, 2)
        c, s = np.cos(cloth.grain[keep]), np.sin(cloth.grain[keep])
        # (κ_ww, κ_wf, κ_ff) from the symmetrised gradient of the interpolated gradients:
        # weights on G_u and G_v of each corner
        gu, gv = grad[..., 0], grad[..., 1]
        cc, ss, cs, c2 = (c * c)[:, None], (s * s)[:, None], (c * s)[:, None], (c * c - s * s)[:, None]
        on_u = np.stack([cc * gu + cs * gv, -cs * gu + 0.5 * c2 * gv, ss * gu - cs * gv], 1)  # (E, 3, 3)
        on_v = np.stack([ss * gv + cs * gu, cs * gv + 0.5 * c2 * gu, cc * gv - cs * gu], 1)
        E = len(keep)
        r = np.broadcast_to((3 * np.arange(E))[:, None, None] + np.arange(3)[None, :, None], (E, 3, 3))
        corner = np.broadcast_to(tri[:, None, :], (E, 3, 3))
        d = sp.csr_matrix(
            (np.concatenate([on_u.ravel(), on_v.ravel()]),
             (np.concatenate([r.ravel(), r.ravel()]), np.concatenate([2 * corner.ravel(), 2 * corner.ravel() + 1]))),
            shape=(3 * E, 2 * n))
        curvature = (d @ g).tocsr()
        tri_index, tri_stencil = _pad(curvature, 3)
        tri_rigidity = np.broadcast_to(np.eye(3), (E, 3, 3))
        tri_area = cloth.face_areas()[keep]

        # edge consistency: edges of moving triangles, except those between two held particles
        e = np.sort(tri[:, [[1, 2], [2, 0], [0, 1]]].reshape(-1, 2), 1)
        key = e[:, 0].astype(np.int64) * n + e[:, 1]
        unique, inverse = np.unique(key, return_inverse=True)
        e_area = np.bincount(inverse, np.repeat(tri_area / 3, 3))
        turn = np.repeat(np.exp(2j * cloth.grain[keep]), 3)  # grain as a direction (mod π)
        e_grain = np.bincount(inverse, turn.real) + 1j * np.bincount(inverse, turn.imag)
        i, j = unique // n, unique % n
        moving = ~(held[i] & held[j])
        i, j, e_area, e_grain = i[moving], j[moving], e_area[moving], e_grain[moving]
        m = len(i)
        delta = uv[j] - uv[i]
        length2 = np.sum(delta**2, 1)
        rows = np.arange(m)
        diff = sp.csr_matrix((np.concatenate([np.ones(m), -np.ones(m)]), (np.tile(rows, 2), np.concatenate([j, i]))),
                             shape=(m, n))
        pick = lambda idx, comp: sp.csr_matrix((delta[:, comp], (rows, 2 * idx + comp)), shape=(m, 2 * n))
        trapezoid = 0.5 * (pick(i, 0) + pick(i, 1) + pick(j, 0) + pick(j, 1)) @ g
        residual = sp.diags(np.sqrt(edge_consistency) / length2) @ (diff - trapezoid)
        residual = residual.tocoo()
        edge_index, edge_stencil = _pad(sp.csr_matrix((residual.data, (3 * residual.row, residual.col)),
                                                      shape=(3 * m, n)), 3)
        # the strip rigidity along the edge: (√B_w cos²α + √B_f sin²α)², α from the warp
        alpha = np.arctan2(delta[:, 1], delta[:, 0]) - 0.5 * np.angle(e_grain)
        ca, sa = np.cos(alpha) ** 2, np.sin(alpha) ** 2
        edge_rigidity = np.zeros((m, 3, 3))
        edge_rigidity[:, 0] = np.stack([ca * ca, ca * sa, sa * sa], 1)

        k = max(tri_index.shape[1], edge_index.shape[1])
        widen = lambda a: np.concatenate([a, np.repeat(a[:, :1], k - a.shape[1], axis=1)], 1)  # weight-0 members
        index = np.concatenate([widen(tri_index), widen(edge_index)])
        stencil = np.concatenate([np.pad(a, ((0, 0), (0, 0), (0, k - a.shape[2]))) for a in (tri_stencil, edge_stencil)])
        elements = dict(index=to_device(index, dtype=jnp.int32), stencil=to_device(stencil),
                        rigidity=to_device(np.concatenate([tri_rigidity, edge_rigidity])),
                        area=to_device(np.concatenate([tri_area, e_area])))
        pairs, parts = cls(**elements, rows=jnp.zeros((n, 0), jnp.int32),
                           row_parts=jnp.zeros((3, n, 0))).stiffness_parts(n)
        rows, row_parts = _by_rows(n, pairs, parts)
        return cls(**elements, rows=to_device(rows, dtype=jnp.int32), row_parts=to_device(row_parts))


def _by_rows(n: int, pairs: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entries (i, j) with values (3, M) as padded rows: columns (n, w) (padding: i
    itself) and values (3, n, w) (padding: 0)."""
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    i, j, values = pairs[order, 0], pairs[order, 1], values[:, order]
    counts = np.bincount(i, minlength=n)
    width = int(counts.max(initial=1))
    slot = np.arange(len(i)) - np.repeat(np.cumsum(counts) - counts, counts)
    rows = np.repeat(np.arange(n)[:, None], width, 1)
    rows[i, slot] = j
    row_values = np.zeros((values.shape[0], n, width))
    row_values[:, i, slot] = values
    return rows, row_values


def _rows_times(values: Float[Array, "N w"], rows: Int[Array, "N w"], x: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    """H x for a matrix given by its padded rows."""
    return jnp.einsum("nw,nwc->nc", values, x[rows])


def _element_energies(xe, weights, stencil, rigidity, area):
    """½ A_e Σ_r (rigidity[e, r] · w) |stencil[e, r] · x_e|² for every element (E,), J."""
    kappa = jnp.einsum("erk,ekc->erc", stencil, xe)
    return 0.5 * area * jnp.sum((rigidity @ weights) * jnp.sum(kappa**2, -1), -1)


def _element_sum(x, weights, stencil, rigidity, area, index):
    return jnp.sum(_element_energies(x[index], weights, stencil, rigidity, area))


@jax.custom_jvp
def _bending_energy(x, weights, stencil, rigidity, area, index, rows, row_parts):
    """`Bending`'s energy, J: summed over the elements (exact, and zero on flat states to
    round-off), with the derivative in x written out as H x on the Hessian's padded rows
    (a gather per row). Autodiff of the element sums would transpose their gathers into
    scatters, which XLA runs slowly on a CPU: 8× slower gradients and Hessian–vector
    products at 10⁴ particles. The derivatives in the other arguments are the element
    sums' own (`rows`, `row_parts` enter only through H)."""
    return _element_sum(x, weights, stencil, rigidity, area, index)


def _bending_energy_jvp(primals, tangents):
    x, weights, stencil, rigidity, area, index, rows, row_parts = primals
    dx, dweights, dstencil, drigidity, darea, _, _, _ = tangents
    zero = lambda t: isinstance(t, jax.custom_derivatives.SymbolicZero)
    e = _element_sum(x, weights, stencil, rigidity, area, index)
    de = jnp.zeros((), e.dtype)
    if not zero(dx):  # (differentiated again, H x gives the second derivatives)
        hx = _rows_times(jnp.einsum("a,anw->nw", weights, row_parts), rows, x)
        de = de + jnp.vdot(hx, dx)
    others = [(a, t) for a, t in zip((weights, stencil, rigidity, area), (dweights, dstencil, drigidity, darea))]
    if not all(zero(t) for _, t in others):
        inst = [jnp.zeros_like(a) if zero(t) else t for a, t in others]
        de = de + jax.jvp(lambda *a: _element_sum(x, *a, index), [a for a, _ in others], inst)[1]
    return e, de


_bending_energy.defjvp(_bending_energy_jvp, symbolic_zeros=True)


def _pairs_and_values(parts: list[sp.csr_matrix]) -> tuple[np.ndarray, np.ndarray]:
    """Three sparse matrices on one pattern: the pairs (M, 2) and their values (3, M)."""
    pattern = sum(abs(q) for q in parts).tocoo()
    values = np.stack([np.asarray(q[pattern.row, pattern.col]).ravel() for q in parts])
    return np.stack([pattern.row, pattern.col], 1), values


def _inverse_sym3(m: Float[Array, "E 3 3"]) -> Float[Array, "E 3 3"]:
    """Inverse of a batch of symmetric 3×3 matrices by the adjugate."""
    a, b, c = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    d, e, f = m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * C
    adj = jnp.stack([jnp.stack([A, B, C], -1), jnp.stack([B, D, E], -1), jnp.stack([C, E, F], -1)], -2)
    return adj / det[:, None, None]



class StructuredBending(AbstractBending):
    """Bend springs on six-particle stencils: fast and second-order on structured meshes only.

    The former clothjax bending (kept for the lab's own grids and polar discs, where it is
    measured second-order: 0.092° from the heavy elastica over Γ = 1…30 on the 5 mm grid).
    Its stencils couple particles at most two edges apart, so its factorisations are 2–4×
    cheaper than `Bending`'s; on irregular triangulations (and grids with mixed diagonals)
    it does not converge (1.5° at 5 and 2.5 mm on jittered Delaunay strips): use `Bending`.

    For each triangle T, the quadratic q(w, f) that takes the particle values at T's three
    vertices and satisfies one condition per edge gives the curvature tensor
    κ = (∂²q/∂w², ∂²q/∂w∂f, ∂²q/∂f²) of each coordinate of x, linear in the positions:

    - interior edge: q takes the value of the particle across the edge;
    - clamped edge (the triangle across is held, e.g. in the cantilever clamp or under the
      Cusick top disc): q's slope across the edge equals the slope of that held triangle.
      Treating such an edge like an interior one would fit a parabola through the clamp and
      halve the curvature at the clamp (a first-order error in the drape);
    - free edge: the slope across the edge is free and the energy is minimised over it,
      which is the natural (moment-free) condition of a free edge.

    The energy ½ Σ_T A_T Σ_xyz (B_w κ_ww² + 2√(B_w B_f) κ_wf² + B_f κ_ff²) is quadratic in
    the positions, invariant under rigid motions, zero for any flat state, and exact for
    isometric bending of the continuum plate (Poisson ratio 0, Huber's twist rigidity
    √(B_w B_f)), so a strip in cylindrical bending is a discrete elastica of second order.

    Attributes:
        index: (E, 6) the triangle's vertices, then the particle across each edge (for a
            free edge: a placeholder with zero weight).
        curvature: (E, 3, 6) weights giving (κ_ww, κ_wf, κ_ff) from the six values, 1/m².
        free: (E, 3, 3) how the free slope of each free edge enters κ, 1/m (zero columns for
            other edges).
        is_free: (E, 3) which edges are free.
        area: (E,) rest area, m².
    """

    index: Int[Array, "E 6"]
    curvature: Float[Array, "E 3 6"]
    free: Float[Array, "E 3 3"]
    is_free: Bool[Array, "E 3"]
    area: Float[Array, " E"]

    def stencils(self, fabric: Fabric) -> Float[Array, "E 3 6"]:
        """Curvature weights of every element after minimising over its free edge slopes.

        κ = A y + B t with t the free slopes; the minimiser of κᵀWκ over t gives
        κ = (A − B (BᵀWB)⁻¹ BᵀW A) y. Written out for 3×3 blocks (batched small solves
        are slow on CPU)."""
        w = self.curvature_weights(fabric)
        a, b = self.curvature, self.free
        wb = w[:, None] * b  # W B, (E, 3, 3)
        m = jnp.einsum("eai,eaj->eij", b, wb) + jax.vmap(jnp.diag)(jnp.where(self.is_free, 0.0, 1.0))
        return a - jnp.einsum("eai,eij,ebj,ebk->eak", b, _inverse_sym3(m), wb, a)

    def _element_energies(self, xe: Float[Array, "E 6 3"], fabric: Fabric) -> Float[Array, " E"]:
        kappa = jnp.einsum("eak,ekc->eac", self.stencils(fabric), xe)
        return 0.5 * self.area * jnp.einsum("a,eac->e", self.curvature_weights(fabric), kappa**2)

    def hessian_pairs(self, n_particles: int) -> np.ndarray:
        index = np.asarray(self.index)
        return np.stack(np.broadcast_arrays(index[:, :, None], index[:, None, :]), -1).reshape(-1, 2)

    def hessian_values(self, fabric: Fabric) -> Float[Array, " M"]:
        return self.element_hessians(fabric).ravel()

    def element_hessians(self, fabric: Fabric) -> Float[Array, "E 6 6"]:
        """Each element's Hessian over its stencil (times I₃), N/m."""
        # The energy is quadratic: Hessian = A (Sᵀ W S) ⊗ I₃, independent of x.
        s = self.stencils(fabric)
        return self.area[:, None, None] * jnp.einsum("eak,a,eal->ekl", s, self.curvature_weights(fabric), s)

    def abs_row_sums(self, fabric, n_particles):  # a bound: the elements' rows summed
        return jnp.zeros(n_particles).at[self.index].add(jnp.sum(jnp.abs(self.element_hessians(fabric)), -1))

    @classmethod
    def build(cls, cloth: Cloth, held: np.ndarray, strict: bool = True) -> "StructuredBending":
        """The bending elements of `cloth` with the particles `held` (N,) fixed. With
        `strict=False` (a preconditioner's stand-in for `Bending`) a triangle whose six
        points admit no quadratic is left out instead of raising `MeshError`."""
        faces, uv = cloth.faces, cloth.uv
        face_held = held[faces].all(1)
        keep = np.nonzero(~held[faces].all(1))[0]
        tri = faces[keep]
        neighbours = cloth.edge_neighbours()[keep]  # (E, 3, 2)
        nface, nlocal = neighbours[..., 0], neighbours[..., 1]
        kind = np.where(nface < 0, 0, np.where(face_held[np.maximum(nface, 0)], 1, 2))  # free/clamped/interior
        flap = np.where(nface < 0, tri[:, :1], faces[np.maximum(nface, 0), np.maximum(nlocal, 0)])

        c, s = np.cos(cloth.grain[keep]), np.sin(cloth.grain[keep])

        def frame(points):  # (E, ..., 2) uv -> each face's grain frame
            u, v = points[..., 0], points[..., 1]
            cc, ss = c.reshape((-1,) + (1,) * (u.ndim - 1)), s.reshape((-1,) + (1,) * (u.ndim - 1))
            return np.stack([cc * u + ss * v, -ss * u + cc * v], -1)

        p, pf = frame(uv[tri]), frame(uv[flap])
        centre = p.mean(1, keepdims=True)
        area = 0.5 * np.abs(np.cross(np.pad(p[:, 1] - p[:, 0], ((0, 0), (0, 1))),
                                     np.pad(p[:, 2] - p[:, 0], ((0, 0), (0, 1))))[:, 2])
        ell = np.sqrt(area)[:, None, None]

        def value_rows(points):  # q at points, in the scaled monomial basis
            d = (points - centre) / ell
            return np.stack([np.ones_like(d[..., 0]), d[..., 0], d[..., 1],
                             0.5 * d[..., 0] ** 2, d[..., 0] * d[..., 1], 0.5 * d[..., 1] ** 2], -1)

        i_loc, j_loc = np.array([1, 2, 0]), np.array([2, 0, 1])  # endpoints of edge k
        pi, pj = p[:, i_loc], p[:, j_loc]
        edge = pj - pi
        normal = np.stack([edge[..., 1], -edge[..., 0]], -1) / np.linalg.norm(edge, axis=-1, keepdims=True)
        d_mid = (0.5 * (pi + pj) - centre) / ell
        n0, n1 = normal[..., 0], normal[..., 1]
        zero = np.zeros_like(n0)
        slope_rows = np.stack([zero, n0, n1, n0 * d_mid[..., 0], n0 * d_mid[..., 1] + n1 * d_mid[..., 0],
                               n1 * d_mid[..., 1]], -1) / ell

        E = len(keep)
        M = np.zeros((E, 6, 6))
        M[:, :3] = value_rows(p)
        M[:, 3:] = np.where((kind == 2)[..., None], value_rows(pf), slope_rows)
        R = np.zeros((E, 6, 6))
        R[:, np.arange(3), np.arange(3)] = 1.0
        rows = np.arange(3) + 3
        R[:, rows, rows] = (kind == 2)
        # clamped edge: slope of the held neighbour's linear interpolant on (i, j, flap)
        rest = np.stack([pj - pi, pf - pi], -1)  # (E, 3, 2, 2), columns
        clamped = kind == 1
        safe = np.where(clamped[..., None, None], rest, np.eye(2))
        grad = np.linalg.inv(safe)  # rows: gradients of the barycentric functions of j, flap
        gj, gf = grad[..., 0, :], grad[..., 1, :]
        gi = -gj - gf
        for k in range(3):
            w = clamped[:, k]
            R[w, 3 + k, i_loc[k]] += np.sum(gi[w, k] * normal[w, k], -1)
            R[w, 3 + k, j_loc[k]] += np.sum(gj[w, k] * normal[w, k], -1)
            R[w, 3 + k, 3 + k] += np.sum(gf[w, k] * normal[w, k], -1)
        free_rhs = np.zeros((E, 6, 3))
        free_rhs[:, rows, np.arange(3)] = kind == 0

        cond = np.linalg.cond(M)
        well_posed = cond < 1e10
        if strict and not np.all(well_posed):
            bad = keep[int(np.argmax(np.where(np.isfinite(cond), cond, np.inf)))]
            raise MeshError(f"degenerate bending stencil at triangle {int(bad)} (badly shaped or folded mesh)")
        Minv = np.linalg.inv(np.where(well_posed[:, None, None], M, np.eye(6)))
        area = np.where(well_posed, area, 0.0)
        kind = np.where(well_posed[:, None], kind, 2)  # (no free slopes to solve for)
        scale = 1.0 / ell**2
        return cls(
            index=to_device(np.concatenate([tri, flap], 1)),
            curvature=to_device((Minv @ R)[:, 3:] * scale),
            free=to_device((Minv @ free_rhs)[:, 3:] * scale),
            is_free=to_device(kind == 0),
            area=to_device(area),
        )


