"""Sparse symmetric matrices: a fill-reducing sparse Cholesky factorisation (CHOLMOD).

The banded Cholesky (`clothjax.banded`) costs O(n b²) with a bandwidth set by the mesh's
ordering; on a closed garment, or a mesh whose stencils reach a few particles out, any
ordering has a wide band. CHOLMOD's supernodal factorisation with a fill-reducing (AMD)
ordering costs what the fill needs instead, O(n^1.5) for a surface mesh. It comes from
cvxopt's wheels (SuiteSparse built in, so nothing else to install); measured on the 2-core
CI machine (triangle meshes of 10⁴–4·10⁴ particles with dense 3×3 blocks) it refactorises
as fast as MKL's PARDISO, 10–15× faster than QDLDL, cholespy (no separate numeric
refactorisation) or SuperLU, with a tenth of PARDISO's install size.

Storage: the lower triangle of the matrix in compressed sparse columns, its values in one
flat array (plus a scratch slot for entries that are not stored: the upper triangle and
fixed degrees of freedom), so element matrices are scattered into it with `.at[slots].add`
exactly as into the banded storage. The symbolic analysis (ordering and elimination tree)
is done once per sparsity pattern; each Newton step only refactorises numerically.

The factors live on the host. `cholesky` returns a handle to one of a pool of CHOLMOD
factors kept per pattern. A factor stays its caller's until the caller hands it back:
`release`, or a factorisation that `replaces` it (the next Newton step's), so solves
running at once on one mesh (fits on several threads) each keep their own. Solves check
that the handle's factor has not been reused since (more live factors than the pool
raise instead of solving with the wrong matrix). Like the banded solver, it is never
differentiated, works under `jit` and `vmap` (one call per batch member), and is called
as an XLA FFI target (`clothjax.hostcall`), so the programs that call it can be cached
across processes: the program names its pattern by a digest of the pattern's structure,
which every process that builds the scene registers again.
"""

from __future__ import annotations

import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .hostcall import HostFunction, Interned, digest

POOL_SIZE = 64
"""Factors kept per sparsity pattern (live at once: one per drape of a vmapped batch)."""

KEPT = 8
"""Factors a pattern keeps before it reuses ones that were never handed back but have been
solved with (code that factorises without `release`): the settle and gradient solves
release theirs, so this bounds the memory of other callers, not theirs."""


class _Pattern:
    """The host side of a sparsity pattern: lower-triangle CSC structure, the CHOLMOD
    matrix whose values are overwritten per factorisation, and the pool of factors.
    Interned by content (`_intern`), so scenes of one mesh share compiled solvers."""

    def __init__(self, n: int, indptr: np.ndarray, indices: np.ndarray, key: int):
        self.n, self.indptr, self.indices, self.key = n, indptr, indices, key
        # column-major keys col·n + row of the stored entries (sorted): for slot look-ups
        self.keys = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr)) * n + indices
        self.lock = threading.Lock()
        self.matrix = None
        # [CHOLMOD factor, generation, last use, solved with since, handed back]
        self.factors: list = []
        self.clock = 0

    def __reduce__(self):  # pickled as its structure (a saved program's key names it so), never its factors
        return _intern, (self.n, self.indptr, self.indices)

    def _cholmod_matrix(self):
        from cvxopt import matrix, spmatrix

        if self.matrix is None:
            cols = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
            self.matrix = spmatrix(matrix(np.ones(len(self.indices))), matrix(self.indices.astype(np.int64)),
                                   matrix(cols), (self.n, self.n))
            self.values = matrix(0.0, (len(self.indices), 1))
            self.view = np.asarray(memoryview(self.values)).reshape(-1)  # writable alias of `values`
        return self.matrix

    def _owned(self, slot: int, generation: int) -> bool:
        return 0 <= slot < len(self.factors) and self.factors[slot][1] == generation

    def _free_slot(self, replaces: tuple[int, int]) -> int | None:
        """The slot for a new factor: the one it replaces, else a handed-back one, else (once
        the pool holds `KEPT`) one solved with and never handed back, else a new one, else the
        least recently used (whose owner's next solve then raises). None: append one."""
        if self._owned(*replaces):
            return replaces[0]
        by_age = lambda ks: min(ks, key=lambda k: self.factors[k][2])
        back = [k for k, entry in enumerate(self.factors) if entry[4]]
        if back:
            return by_age(back)
        used = [k for k, entry in enumerate(self.factors) if entry[3]]
        if used and len(self.factors) >= KEPT:
            return by_age(used)
        if len(self.factors) < POOL_SIZE:
            return None
        return by_age(range(len(self.factors)))

    def factorise(self, values: np.ndarray, replaces: tuple[int, int] = (-1, -1)) -> tuple[int, int, bool]:
        """Factorise the matrix with these (lower CSC) values, in the slot of the factor
        `replaces` (slot, generation) if that is still the caller's: (slot, generation, ok)."""
        from cvxopt import cholmod

        with self.lock:
            a = self._cholmod_matrix()
            self.view[:] = values
            a.V = self.values
            self.clock += 1
            slot = self._free_slot(replaces)
            if slot is None:
                self.factors.append([cholmod.symbolic(a, uplo="L"), 0, 0, False, False])
                slot = len(self.factors) - 1
            entry = self.factors[slot]
            entry[1] += 1
            entry[2] = self.clock
            entry[3] = entry[4] = False
            try:
                cholmod.numeric(a, entry[0])
                ok = True
            except ArithmeticError:  # not positive definite
                ok = False
            return slot, entry[1], ok

    def release(self, slot: int, generation: int) -> None:
        """Hand the factor back (a no-op if it has been reused already)."""
        with self.lock:
            if self._owned(slot, generation):
                self.factors[slot][4] = True

    def solve(self, slot: int, generation: int, b: np.ndarray) -> np.ndarray:
        from cvxopt import cholmod, matrix

        with self.lock:
            entry = self.factors[slot]
            if entry[1] != generation:
                raise RuntimeError(
                    "a sparse Cholesky factor was solved with after it was replaced, released, or reused "
                    f"because more than {POOL_SIZE} factorisations of one mesh were live at once (split "
                    "the vmapped batch, or hand factors back with SparseLayout.release)")
            entry[2] = self.clock
            entry[3] = True
            x = matrix(np.ascontiguousarray(b, dtype=np.float64))
            cholmod.solve(entry[0], x)
            return np.asarray(x).reshape(b.shape)


# a pattern (and its factors) lives as long as a scene or a compiled solver holds it
_PATTERNS: Interned[_Pattern] = Interned("sparsity pattern")


def _intern(n: int, indptr: np.ndarray, indices: np.ndarray) -> _Pattern:
    key = digest(n, indptr, indices)
    return _PATTERNS.get(key, lambda: _Pattern(n, indptr, indices, key))


def _host_factorise(args, results):
    (key, replaces, values), (handle, ok) = args, results
    slot, generation, good = _PATTERNS[key].factorise(values[:-1], (int(replaces[0]), int(replaces[1])))
    handle[...] = (slot, generation)
    ok[...] = good


def _host_release(args, results):
    (key, handle, after), (out,) = args, results
    _PATTERNS[key].release(int(handle[0]), int(handle[1]))
    out[...] = after


def _host_solve(args, results):
    (key, handle, b), (x,) = args, results
    x[...] = _PATTERNS[key].solve(int(handle[0]), int(handle[1]), b)


_factorise = HostFunction("clothjax_cholmod_factorise", _host_factorise)
_solve = HostFunction("clothjax_cholmod_solve", _host_solve)
_release = HostFunction("clothjax_cholmod_release", _host_release)

NO_FACTOR = (-1, -1)
"""The handle of no factor (`SparseLayout.factorise(replaces=...)` of a first factorisation)."""


class SparseLayout(eqx.Module):
    """Shape of a symmetric sparse matrix of n_dof unknowns (lower triangle, CSC).

    Build with `SparseLayout.from_pairs`; the layout is static (it picks the compiled
    solver) and shared by every scene with the same pattern."""

    n_dof: int = eqx.field(static=True)
    pattern: _Pattern = eqx.field(static=True)

    @classmethod
    def from_pairs(cls, n_dof: int, pairs: Int[np.ndarray, "P 2"]) -> "SparseLayout":
        """The pattern holding the diagonal and every DOF pair (p, q) in `pairs` (either order)."""
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        lo, hi = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
        diag = np.arange(n_dof, dtype=np.int64)
        col, row = np.concatenate([lo, diag]), np.concatenate([hi, diag])
        key = np.unique(col * n_dof + row)
        col, row = key // n_dof, key % n_dof
        indptr = np.concatenate([[0], np.cumsum(np.bincount(col, minlength=n_dof))]).astype(np.int64)
        return cls(n_dof=int(n_dof), pattern=_intern(int(n_dof), indptr, row.astype(np.int64)))

    @property
    def nnz(self) -> int:
        return len(self.pattern.indices)

    @property
    def size(self) -> int:
        return self.nnz + 1

    @property
    def scratch(self) -> int:
        return self.nnz

    def slots(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Flat storage index of entries (p, q) (DOF index arrays, −1 = fixed DOF)."""
        p, q = np.broadcast_arrays(np.asarray(p, np.int64), np.asarray(q, np.int64))
        stored = (p >= 0) & (q >= 0) & (p >= q)
        pt = self.pattern
        qs, ps = np.where(stored, q, 0), np.where(stored, p, 0)
        # column q holds rows indices[indptr[q]:indptr[q+1]], sorted: a per-column search
        key = qs * self.n_dof + ps
        all_keys = pt.keys
        pos = np.searchsorted(all_keys, key)
        pos = np.minimum(pos, len(all_keys) - 1)
        found = stored & (all_keys[pos] == key)
        if np.any(stored & ~found):
            raise ValueError("an element couples DOFs outside the sparse pattern")
        return np.where(found, pos, self.scratch).astype(np.int32)

    def element_slots(self, dofs: np.ndarray) -> np.ndarray:
        """(E, m, m) storage slots of element matrices whose rows are the DOFs `dofs` (E, m)."""
        return self.slots(dofs[:, :, None], dofs[:, None, :])

    def diagonal_slots(self) -> np.ndarray:
        return self.slots(np.arange(self.n_dof), np.arange(self.n_dof))

    def zeros(self) -> Float[Array, " size"]:
        return jnp.zeros(self.size)

    def factorise(self, flat: Float[Array, " size"], replaces: Int[Array, "2"] | None = None) -> "SparseCholesky":
        """The Cholesky factor of the matrix stored in `flat` (see `sparse_cholesky`), in
        place of the factor whose `token` is `replaces` (which its caller is done with)."""
        return sparse_cholesky(self, flat, replaces)

    def no_factor(self) -> Int[Array, "2"]:
        """The token of no factor: `replaces` of a first factorisation."""
        return jnp.asarray(NO_FACTOR, jnp.int64)

    def release(self, token: Int[Array, "2"], after: Array) -> Array:
        """Hand the factor `token` back once `after` has been computed; returns `after`
        (use the result, so that the release happens then)."""
        key = jnp.asarray(self.pattern.key, jnp.int64)
        return _release(jax.ShapeDtypeStruct(after.shape, after.dtype), key, token, after)

    def abs_row_sums(self, flat: Float[Array, " size"]) -> Float[Array, " n"]:
        """Σ_q |A_pq| for every row p (Gershgorin bounds)."""
        pt = self.pattern
        cols = np.repeat(np.arange(self.n_dof), np.diff(pt.indptr))
        v = jnp.abs(flat[:-1])
        off = jnp.asarray(pt.indices != cols)
        rows = jnp.zeros(self.n_dof).at[jnp.asarray(pt.indices)].add(v)
        return rows.at[jnp.asarray(cols)].add(jnp.where(off, v, 0.0))


class SparseCholesky(eqx.Module):
    """A handle to a CHOLMOD factor of a symmetric positive definite sparse matrix."""

    layout: SparseLayout
    handle: Int[Array, "2"]  # (slot in the pattern's pool, generation)
    ok: Array  # False if the matrix was not positive definite

    @property
    def token(self) -> Int[Array, "2"]:
        """What names this factor to `SparseLayout.factorise(replaces=)` and `release`."""
        return self.handle

    def solve(self, b: Float[Array, " n"]) -> Float[Array, " n"]:
        """A⁻¹ b."""
        key = jnp.asarray(self.layout.pattern.key, jnp.int64)
        return _solve(jax.ShapeDtypeStruct(b.shape, jnp.float64), key, self.handle, b.astype(jnp.float64))


def sparse_cholesky(layout: SparseLayout, flat: Float[Array, " size"],
                    replaces: Int[Array, "2"] | None = None) -> SparseCholesky:
    """Factorise the symmetric sparse matrix stored in `flat` (numerically: the pattern's
    symbolic analysis is reused), reusing the slot of the factor `replaces` if given."""
    key = jnp.asarray(layout.pattern.key, jnp.int64)
    replaces = layout.no_factor() if replaces is None else jnp.asarray(replaces, jnp.int64)
    handle, ok = _factorise((jax.ShapeDtypeStruct((2,), jnp.int64), jax.ShapeDtypeStruct((), jnp.bool_)),
                            key, replaces, flat.astype(jnp.float64))
    return SparseCholesky(layout, handle, ok)
