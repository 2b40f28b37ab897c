"""Symmetric banded matrices: ordering, assembly and Cholesky factorisation.

The stiffness matrix of a cloth couples only particles that share an element. Ordered by
reverse Cuthill–McKee (or a coordinate sweep, whichever is narrower), it is banded with a
half-bandwidth b of a few mesh rows, so its Cholesky factor costs O(n b²) time and O(n b)
memory, where a dense Jacobian would cost O(n³) and O(n²). This is the equilibrium
solver's preconditioner (and, when it is exact, its direct solver).

Storage is LAPACK's lower band format transposed, flattened: entry (p, q), p ≥ q, of an
n × n matrix is at q·(b + 1) + (p − q), so that the (n, b + 1) array is LAPACK's (b + 1, n)
column-major band array without a copy; one extra scratch slot absorbs entries that are
not stored (the upper triangle and fixed degrees of freedom). The factorisation and solves call LAPACK's banded
Cholesky (dpbtrf / dpbtrs, via SciPy) as XLA FFI targets (`clothjax.hostcall`), which
hand LAPACK XLA's own buffers (`pure_callback` copies every operand: 4.5 MB per solve of a
Cusick drape's factor, 3/4 of the solve's time) and, unlike a Python callback, leave the
programs that call them cacheable across processes: XLA has no banded Cholesky, and
LAPACK's is 4× faster on CPU than a blocked one written in JAX. They are
never differentiated (gradients come from the implicit function theorem), work under
`jit` and `vmap` (one call per batch member).
"""

from __future__ import annotations

import threading
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee
from threadpoolctl import ThreadpoolController

from .hostcall import HostFunction


class BandedLayout(eqx.Module):
    """Shape of a symmetric banded matrix: n_dof unknowns, half-bandwidth `bandwidth`."""

    n_dof: int = eqx.field(static=True)
    bandwidth: int = eqx.field(static=True)

    @property
    def size(self) -> int:
        return (self.bandwidth + 1) * self.n_dof + 1

    @property
    def scratch(self) -> int:
        return self.size - 1

    def slots(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Flat storage index of entries (p, q) (DOF index arrays, −1 = fixed DOF)."""
        d = p - q
        stored = (p >= 0) & (q >= 0) & (d >= 0) & (d <= self.bandwidth)
        return np.where(stored, q * (self.bandwidth + 1) + d, self.scratch).astype(np.int32)

    def element_slots(self, dofs: np.ndarray) -> np.ndarray:
        """(E, m, m) storage slots of element matrices whose rows are the DOFs `dofs` (E, m)."""
        return self.slots(dofs[:, :, None], dofs[:, None, :])

    def diagonal_slots(self) -> np.ndarray:
        return np.arange(self.n_dof, dtype=np.int32) * (self.bandwidth + 1)

    def zeros(self) -> Float[Array, " size"]:
        return jnp.zeros(self.size)

    def factorise(self, flat: Float[Array, " size"], replaces: Array | None = None) -> "BandedCholesky":
        """The Cholesky factor of the matrix stored in `flat` (see `cholesky`). `replaces`
        is ignored: a banded factor is an array of the program, nothing to hand back (as
        is `release`; the sparse layout's factors live on the host)."""
        return cholesky(self, flat)

    def no_factor(self) -> Array:
        return jnp.zeros((0,), jnp.int64)

    def release(self, token: Array, after: Array) -> Array:
        return after

    def abs_row_sums(self, flat: Float[Array, " size"]) -> Float[Array, " n"]:
        """Σ_q |A_pq| for every row p (Gershgorin bounds)."""
        band, n = jnp.abs(self.band(flat)), self.n_dof
        rows = band[:, 0]
        for d in range(1, self.bandwidth + 1):
            rows = rows.at[d:].add(band[: n - d, d]).at[: n - d].add(band[: n - d, d])
        return rows

    def band(self, flat: Float[Array, " size"]) -> Float[Array, "n b1"]:
        """The (n, bandwidth + 1) band array: [q, d] is entry (q + d, q)."""
        return flat[:-1].reshape(self.n_dof, self.bandwidth + 1)


class _OneBlasThread:
    """A context in which the banded solver's LAPACK runs on one thread.

    XLA's threads use the cores around the call, and OpenBLAS threads competing with them
    make dpbtrf tens of times slower. Where scipy ships its own OpenBLAS (its wheels), that
    library is set to one thread once, for the life of the process (numpy's BLAS, a
    separate library, keeps its threads): raising the limit again after each call wakes
    OpenBLAS's thread pool, which then spins on the other core (a warm Cusick drape took
    5.6 s of CPU in 3.0 s, 3.3 s with the pool left at one thread; beside another
    process's garment run it took 8.6–9.9 s, and now two drapes side by side take 2.3–2.8 s
    each). Where scipy's LAPACK is not found, every
    BLAS library is limited around each call instead, re-entrant across threads: the
    first to enter sets the limit, the last to leave restores it. The libraries are found
    once: `threadpool_limits` searches every loaded shared library on each call, which in
    a process that has loaded jax took longer than the factorisations."""

    def __init__(self):
        self._lock, self._inside, self._limiter, self._controller = threading.Lock(), 0, None, None
        self._pinned = None

    def _pin(self):
        import scipy

        controller = ThreadpoolController()
        site = Path(scipy.__file__).resolve().parents[1]  # where scipy and its scipy.libs lie

        def scipys(lib) -> bool:
            folder = Path(lib.filepath).resolve().parent
            return folder.name.startswith("scipy") and site in folder.parents

        own = [lib for lib in controller.lib_controllers if lib.user_api == "blas" and scipys(lib)]
        for lib in own:
            lib.set_num_threads(1)
        self._pinned, self._controller = bool(own), controller

    def __enter__(self):
        with self._lock:
            if self._pinned is None:
                self._pin()
            if not self._pinned:
                if self._inside == 0:
                    self._limiter = self._controller.limit(limits=1, user_api="blas")
                self._inside += 1

    def __exit__(self, *exc):
        with self._lock:
            if not self._pinned:
                self._inside -= 1
                if self._inside == 0:
                    self._limiter.restore_original_limits()
                    self._limiter = None


one_blas_thread = _OneBlasThread()


def _host_factor(args, results):
    # (n, b+1) C-ordered is LAPACK's (b+1, n) column-major band, so the factor is computed
    # in place in the output buffer: one copy of the band.
    (band,), (factor, ok) = args, results
    factor[...] = band
    with one_blas_thread:
        _, info = lapack.dpbtrf(factor.T, lower=1, overwrite_ab=1)
    ok[...] = info == 0


def _host_solve(args, results):
    (factor, b), (x,) = args, results
    x[...] = b
    with one_blas_thread:
        lapack.dpbtrs(factor.T, x, lower=1, overwrite_b=1)


_factorise = HostFunction("clothjax_banded_cholesky", _host_factor)
_solve = HostFunction("clothjax_banded_solve", _host_solve)


class BandedCholesky(eqx.Module):
    """Cholesky factor of a symmetric positive definite banded matrix (lower band form)."""

    factor: Float[Array, "n b1"]
    ok: Array  # False if the matrix was not positive definite

    @property
    def token(self) -> Array:
        """Nothing: see `BandedLayout.factorise`."""
        return jnp.zeros((0,), jnp.int64)

    def solve(self, b: Float[Array, " n"]) -> Float[Array, " n"]:
        """A⁻¹ b."""
        return _solve(jax.ShapeDtypeStruct(b.shape, jnp.float64), self.factor, b.astype(jnp.float64))


def cholesky(layout: BandedLayout, flat: Float[Array, " size"]) -> BandedCholesky:
    """Factorise the symmetric banded matrix stored in `flat`."""
    band = layout.band(flat).astype(jnp.float64)
    factor, ok = _factorise((jax.ShapeDtypeStruct(band.shape, jnp.float64), jax.ShapeDtypeStruct((), jnp.bool_)),
                            band)
    return BandedCholesky(factor, ok)


def matvec(layout: BandedLayout, flat: Float[Array, " size"], x: Float[Array, " n"]) -> Float[Array, " n"]:
    """A @ x for the symmetric banded matrix stored in `flat`."""
    band, n = layout.band(flat), layout.n_dof
    y = band[:, 0] * x
    for d in range(1, layout.bandwidth + 1):
        y = y.at[d:].add(band[: n - d, d] * x[: n - d]).at[: n - d].add(band[: n - d, d] * x[d:])
    return y


def band_ordering(n: int, pairs: Int[np.ndarray, "P 2"], coords: Float[np.ndarray, "n 2"]) -> tuple[np.ndarray, int]:
    """An ordering of n vertices with a narrow band for the coupling graph `pairs`.

    Tries reverse Cuthill–McKee, sweeps along directions and sweeps around the centre;
    returns the ordering (new position → vertex) and its half-bandwidth in vertices.
    """
    if n == 0:
        return np.zeros(0, np.int64), 0
    pairs = np.asarray(pairs).reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    graph = graph + graph.T
    candidates = [np.asarray(reverse_cuthill_mckee(graph, symmetric_mode=True))]
    centred = coords - coords.mean(0)
    polar = np.arctan2(centred[:, 1], centred[:, 0])
    for angle in np.linspace(0, np.pi, 8, endpoint=False):
        # sweeps along a direction (strips, rectangles) ...
        candidates.append(np.argsort(centred @ np.array([np.cos(angle), np.sin(angle)]), kind="stable"))
        # ... and around the centre from a cut at `angle`, both ways at once (annuli: the
        # two fronts meet again opposite the cut, so the ring never closes on itself)
        gap = np.abs(np.angle(np.exp(1j * (polar - angle))))
        candidates.append(np.argsort(gap, kind="stable"))

    def bandwidth(order):
        pos = np.empty(n, np.int64)
        pos[order] = np.arange(n)
        return int(np.max(np.abs(pos[pairs[:, 0]] - pos[pairs[:, 1]]), initial=0))

    widths = [bandwidth(o) for o in candidates]
    best = int(np.argmin(widths))
    return candidates[best], widths[best]
