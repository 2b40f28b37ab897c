"""Compiled programs kept between processes: host functions as FFI targets, and jax's
persistent compilation cache holding the solvers' programs."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import lab
from clothjax.compiled import cache_directory
from clothjax.hostcall import HostFunction


def _double(args, results):
    (x,), (y, total) = args, results
    y[...] = 2 * x
    total[...] = x.sum()


def _fail(args, results):
    raise ValueError("the host function failed on purpose")


double = HostFunction("clothjax_test_double", _double)
fail = HostFunction("clothjax_test_fail", _fail)


def test_a_host_function_runs_in_jit_and_vmap_on_xla_buffers():
    shapes = lambda x: (jax.ShapeDtypeStruct(x.shape, x.dtype), jax.ShapeDtypeStruct((), x.dtype))
    f = jax.jit(lambda x: double(shapes(x), x))
    x = jnp.arange(6.0).reshape(2, 3)
    y, total = f(x)
    np.testing.assert_array_equal(y, 2 * np.arange(6.0).reshape(2, 3))
    assert float(total) == 15.0
    ys, totals = jax.vmap(lambda x: double(shapes(x), x))(jnp.stack([x, x + 1]))  # one call per member
    np.testing.assert_array_equal(ys[1], 2 * (np.arange(6.0).reshape(2, 3) + 1))
    np.testing.assert_array_equal(totals, [15.0, 21.0])


def test_an_exception_in_a_host_function_is_raised_naming_it():
    f = jax.jit(lambda x: fail(jax.ShapeDtypeStruct(x.shape, x.dtype), x))
    with pytest.raises(Exception, match="clothjax_test_fail: ValueError: the host function failed on purpose"):
        jax.block_until_ready(f(jnp.ones(3)))


def test_settle_raises_a_settle_error_outside_and_inside_jit(cotton):
    fabric = cotton.replace(bend=cotton.bend / 30)
    with pytest.raises(cj.SettleError, match="did not reach equilibrium"):
        lab.cantilever(fabric, length=0.05, max_steps=1)
    with pytest.raises(Exception, match="did not reach equilibrium"):  # the check inside the caller's program
        jax.block_until_ready(jax.jit(lambda f: lab.cantilever(f, length=0.05, max_steps=1).positions)(fabric))


def test_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("CLOTHJAX_CACHE", str(tmp_path / "here"))
    assert cache_directory() == tmp_path / "here"
    for off in ("off", "0", "none", ""):
        monkeypatch.setenv("CLOTHJAX_CACHE", off)
        assert cache_directory() is None
    monkeypatch.delenv("CLOTHJAX_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_directory() == tmp_path / "clothjax" / "jax"


SOLVES = textwrap.dedent("""
    import functools, logging, sys
    import numpy as np
    hits = []
    class Hits(logging.Handler):
        def emit(self, record):
            if "cache hit" in record.getMessage():
                hits.append(record.getMessage().split("'")[1])
    log = logging.getLogger("jax._src.compiler")
    log.setLevel(logging.DEBUG)
    log.addHandler(Hits())
    import jax
    import clothjax as cj
    from clothjax import lab, solve
    from clothjax.compiled import SAVED
    traces = []
    solver = solve._settle.fn
    @functools.wraps(solver)
    def counted(*args, **kwargs):  # runs only when the solver is traced
        traces.append(1)
        return solver(*args, **kwargs)
    solve._settle.fn = counted
    fabric = cj.named_fabrics()["cotton"].replace(bend=2e-5)
    banded = lab.cantilever(fabric, length=0.05, elements=(8, 3))
    cloth, _ = lab.cantilever_scene(0.05, 0.025, "warp", None, "delaunay", 0)
    scene = cj.Scene.build(cloth, held=cloth.uv[:, 0] <= 1e-9, solver="sparse")
    sparse = cj.settle(scene, fabric, lab.cantilever_start(cloth, fabric, 0.05, 0.0))
    np.save(sys.argv[1], np.concatenate([np.asarray(banded.positions).ravel(), np.asarray(sparse.positions).ravel()]))
    print(jax.config.jax_compilation_cache_dir, len(hits), len(traces), SAVED.saved, SAVED.loaded)
""")


def _run(code, env, *args):
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.split()


def test_a_second_process_loads_the_solvers_programs_from_the_cache(tmp_path):
    env = {**os.environ, "CLOTHJAX_CACHE": str(tmp_path / "cache")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    directory, hits, traces, saved, loaded = _run(SOLVES, env, str(tmp_path / "first.npy"))
    assert directory == str(tmp_path / "cache") and hits == "0" and loaded == "0"
    assert traces == "2" and int(saved) >= 2  # the banded and the sparse settle, whose solves are host functions
    assert len(list((tmp_path / "cache" / "exported").glob("*.bin"))) == int(saved)
    _, hits, traces, saved, loaded = _run(SOLVES, env, str(tmp_path / "second.npy"))
    # both solvers loaded: neither traced nor compiled again
    assert traces == "0" and saved == "0" and int(loaded) >= 2 and int(hits) >= 2
    np.testing.assert_array_equal(np.load(tmp_path / "second.npy"), np.load(tmp_path / "first.npy"))
    # and the cache can be turned off
    off = _run("import jax, clothjax; print(jax.config.jax_compilation_cache_dir)",
               {**env, "CLOTHJAX_CACHE": "off"})
    assert off == ["None"]


def test_saved_programs_are_named_by_everything_their_trace_depends_on(tmp_path, monkeypatch):
    from clothjax import compiled
    from clothjax.compiled import LRUJit, SavedPrograms

    saved = SavedPrograms(tmp_path)
    x = {"x": np.arange(3.0)}
    key = saved.key(jnp.cumsum, (("axis", 0),), x)
    assert key is not None and key == saved.key(jnp.cumsum, (("axis", 0),), {"x": np.ones(3)})
    assert key != saved.key(jnp.cumsum, (("axis", 1),), x)  # a static value
    assert key != saved.key(jnp.cumsum, (("axis", 0),), {"x": np.arange(4.0)})  # a shape
    assert key != saved.key(jnp.cumsum, (("axis", 0),), {"x": np.arange(3)})  # a dtype
    assert key != saved.key(jnp.cumprod, (("axis", 0),), x)  # the function
    monkeypatch.setattr(compiled, "MAX_PROGRAMS", 5)
    assert key != saved.key(jnp.cumsum, (("axis", 0),), x)  # a setting of the package
    monkeypatch.undo()
    # a function or class whose code is not in the key is never a reason to reuse a program
    assert saved.key(jnp.cumsum, (lambda: 0,), x) is None
    assert saved.key(jnp.cumsum, (_fail,), x) is None  # this test module's
    assert saved.key(_fail, (), x) is None
    import functools

    assert saved.key(functools.partial(_fail), (), x) is None  # what it wraps is not in the key
    assert saved.key(cj.Scene.build, (), x) is None  # nor what a method is bound to
    assert saved.key(double, (), x) is None  # a callable object's state is not either

    calls = []

    def triple(x):
        calls.append(1)
        return 3 * x

    f = LRUJit(jnp.cumsum, saved=saved)
    np.testing.assert_array_equal(f(np.arange(4.0)), [0, 1, 3, 6])
    assert saved.saved == 1 and len(list(tmp_path.glob("*.bin"))) == 1
    np.testing.assert_array_equal(LRUJit(jnp.cumsum, saved=saved)(np.arange(4.0)), [0, 1, 3, 6])
    assert saved.loaded == 1
    # under grad and vmap the program is traced as with jax.jit
    np.testing.assert_allclose(jax.grad(lambda x: f(x)[-1])(jnp.ones(4)), np.ones(4))
    np.testing.assert_allclose(jax.vmap(f)(jnp.ones((2, 4)))[:, -1], [4.0, 4.0])
    # a file cut short is traced and written again; a local function is traced every time
    next(tmp_path.glob("*.bin")).write_bytes(b"cut short")
    np.testing.assert_array_equal(LRUJit(jnp.cumsum, saved=saved)(np.arange(4.0)), [0, 1, 3, 6])
    assert saved.saved == 2 and saved.loaded == 1
    LRUJit(triple, saved=saved)(np.ones(2))
    LRUJit(triple, saved=saved)(np.ones(2))
    assert len(calls) == 2 and saved.refused == 2
    none = SavedPrograms(tmp_path / "none", keep=False)
    LRUJit(jnp.cumsum, saved=none)(np.ones(2))
    assert not (tmp_path / "none").exists() and none.refused == 1


def test_a_saved_program_compiles_once_for_committed_and_uncommitted_arguments(tmp_path, caplog):
    # A settle started from another program's output (a committed array) after one started
    # from host data compiled the whole saved program again: 17 s for a 2 cm skirt's tightening.
    import logging

    from clothjax.compiled import LRUJit, SavedPrograms

    f = LRUJit(jnp.cumsum, saved=SavedPrograms(tmp_path))
    committed = jax.device_put(jnp.arange(3.0), jax.devices()[0])
    assert committed.committed
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        np.testing.assert_array_equal(f(np.arange(3.0)), [0, 1, 3])  # host data: uncommitted
        np.testing.assert_array_equal(f(committed), [0, 1, 3])
        np.testing.assert_array_equal(f(np.ones(3)), [1, 2, 3])
    compiled = [r for r in caplog.records if r.getMessage().startswith("Compiling jit(call)")]
    assert len(compiled) == 1  # the first call's, and no other


def test_a_program_precompiled_in_another_thread_runs_without_compiling_again(tmp_path, caplog):
    """`LRUJit.precompile` (the fine garment's solver, compiled while the coarse one is sewn)
    compiles the program a later call of the same structure runs: saved between processes
    or not, the call compiles nothing."""
    import logging
    import threading

    from clothjax.compiled import LRUJit, SavedPrograms

    compiles = lambda: sum(r.getMessage().startswith("Finished XLA compilation") for r in caplog.records)
    logging_compiles = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)  # in every thread (`jax.log_compiles()` is this one's)
    try:
        for saved in (SavedPrograms(tmp_path), SavedPrograms(keep=False)):
            f = LRUJit(jnp.cumsum, saved=saved)
            caplog.clear()
            with caplog.at_level(logging.WARNING):
                warm = threading.Thread(target=f.precompile, args=(np.arange(3.0),))
                warm.start()
                warm.join()
                assert compiles() == 1
                np.testing.assert_array_equal(f(np.arange(3.0)), [0, 1, 3])
                np.testing.assert_array_equal(f(np.ones(3)), [1, 2, 3])
                f.precompile(np.zeros(3))  # compiled already: nothing to do
            assert compiles() == 1 and f.n_programs == 1
    finally:
        jax.config.update("jax_log_compiles", logging_compiles)


def test_settle_precompiled_in_another_thread_starts_without_compiling(cotton, caplog):
    """`precompile_settle` compiles the very program `settle` then runs (the structure of
    its arguments, the step limit, the progress callback's token)."""
    import logging
    import threading

    _, scene = lab.cantilever_scene(length=0.04, elements=(11, 2))
    logging_compiles = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)
    try:
        warm = threading.Thread(target=cj.precompile_settle, args=(scene, cotton, scene.positions),
                                kwargs=dict(max_steps=400, progress=True))
        warm.start()
        warm.join()
        reports = []
        with caplog.at_level(logging.WARNING):
            caplog.clear()
            eq = cj.settle(scene, cotton, scene.positions, max_steps=400, progress=lambda *r: reports.append(r))
    finally:
        jax.config.update("jax_log_compiles", logging_compiles)
    assert bool(eq.converged) and len(reports) == int(eq.steps) >= 1
    solver = [r.getMessage() for r in caplog.records
              if r.getMessage().startswith(("Finished XLA compilation of jit(call)", "Finished XLA compilation of jit(run)"))]
    assert not solver, solver


def test_progress_reports_come_from_one_program_for_every_callback(cotton):
    from clothjax.solve import _settle

    first, second = [], []
    a = lab.cantilever(cotton, length=0.05, elements=(8, 3), progress=lambda *r: first.append(r))
    kept = _settle.n_programs
    b = lab.cantilever(cotton, length=0.05, elements=(8, 3), progress=lambda *r: second.append(r))
    assert _settle.n_programs == kept  # the callback is data, not part of the program
    assert len(first) == len(second) == int(a.steps) >= 1
    step, residual, energy, damping = first[-1]
    assert step == int(a.steps) and residual == pytest.approx(float(a.residual)) and damping > 0
    np.testing.assert_array_equal(a.positions, b.positions)
    traced = []  # and under the caller's jit, when the program runs
    jax.block_until_ready(jax.jit(lambda f: lab.cantilever(f, length=0.05, elements=(8, 3),
                                                           progress=lambda *r: traced.append(r)).positions)(cotton))
    assert len(traced) == len(first)
