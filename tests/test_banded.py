import jax.numpy as jnp
import numpy as np

from clothjax.banded import BandedLayout, band_ordering, cholesky, matvec


def random_banded(n, b, seed=0):
    rng = np.random.default_rng(seed)
    a = np.zeros((n, n))
    for d in range(b + 1):
        v = rng.normal(size=n - d)
        a[np.arange(d, n), np.arange(n - d)] = v
    a = a + a.T
    return a + (np.abs(a).sum(1).max() + 1) * np.eye(n)


def store(layout, a):
    n = a.shape[0]
    p, q = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    flat = np.zeros(layout.size)
    np.add.at(flat, layout.slots(p.ravel(), q.ravel()), a.ravel())
    return jnp.asarray(flat)


def test_factor_solve_and_matvec_match_dense():
    n, b = 60, 7
    a = random_banded(n, b)
    layout = BandedLayout(n_dof=n, bandwidth=b)
    flat = store(layout, a)
    x = np.random.default_rng(1).normal(size=n)
    np.testing.assert_allclose(matvec(layout, flat, jnp.asarray(x)), a @ x, rtol=1e-12)
    f = cholesky(layout, flat)
    assert bool(f.ok)
    np.testing.assert_allclose(f.solve(jnp.asarray(a @ x)), x, rtol=1e-10)


def test_indefinite_matrix_is_flagged():
    layout = BandedLayout(n_dof=4, bandwidth=1)
    a = np.diag([1.0, -1.0, 1.0, 1.0])
    assert not bool(cholesky(layout, store(layout, a)).ok)


def test_ordering_narrows_a_scrambled_strip():
    # a 40 x 3 grid graph with scrambled labels: the ordering recovers a narrow band
    rng = np.random.default_rng(0)
    idx = np.arange(120).reshape(40, 3)
    pairs = np.concatenate([np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1),
                            np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)])
    perm = rng.permutation(120)
    coords = np.stack(np.meshgrid(np.arange(40.0), np.arange(3.0), indexing="ij"), -1).reshape(-1, 2)
    order, width = band_ordering(120, perm[pairs], coords[np.argsort(perm)])
    assert width <= 4
    assert sorted(order.tolist()) == list(range(120))


def test_factorisation_leaves_scipys_lapack_on_one_thread_and_numpys_blas_alone():
    """The banded factorisation runs scipy's LAPACK on one thread for good (raising the
    limit after each call woke OpenBLAS's pool to spin on the other core); numpy's BLAS, a
    separate library in the wheels, keeps its threads. Where scipy's LAPACK is not its
    own library, the limit is set around each call instead and nothing stays changed."""
    from threadpoolctl import threadpool_info

    from clothjax.banded import one_blas_thread

    before = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    n, b = 40, 5
    layout = BandedLayout(n_dof=n, bandwidth=b)
    x = cholesky(layout, store(layout, random_banded(n, b))).solve(jnp.ones(n))
    assert np.all(np.isfinite(np.asarray(x)))
    after = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    for path, threads in after.items():
        if one_blas_thread._pinned and "/scipy" in path:
            assert threads == 1, path
        elif path in before:
            assert threads == before[path], path
