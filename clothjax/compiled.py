"""Compiled programs: kept within bounds in a process, and kept on disk between processes.

jax keeps every program it compiles for as long as the jitted function lives, and each
holds memory and about 2,000 memory mappings (a fit's about 9,000): a process that fits
strips of many mesh sizes would run into Linux's `vm.max_map_count` (65,530) after a few
dozen and abort. `lru_jit` compiles like `eqx.filter_jit` but keeps the programs of at
most `maxsize` argument structures (shapes, dtypes, static values), dropping the least
recently used one's, which frees its memory and mappings.

Between processes, jax's own persistent compilation cache keeps every compiled program
(`persistent_cache`, turned on when clothjax is imported): a second
`clothjax demo`, a sweep's worker processes and every later script load the settle,
gradient and fit programs instead of compiling them again (tracing them still takes its
time). The solvers' host functions are FFI targets (`clothjax.hostcall`) so that the
programs calling them can be cached at all.
"""

from __future__ import annotations

import functools
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

MAX_PROGRAMS = 12
"""Argument structures (mesh topologies, in practice) whose programs one function keeps."""


def _structure(args, kwargs):
    """A hashable key of what a compiled program depends on: the tree structure, the arrays'
    shapes and dtypes, and every other leaf's value."""
    leaves, treedef = jax.tree.flatten((args, kwargs))
    return treedef, tuple((leaf.shape, leaf.dtype) if eqx.is_array(leaf) else leaf for leaf in leaves)


class LRUJit:
    """`eqx.filter_jit(fn)` that keeps the compiled programs of the `maxsize` most recently
    used argument structures. Array leaves (jax and NumPy) are traced, every other leaf is
    static, as with `eqx.filter_jit`; calls, `jax.grad`, `jax.vmap` and nesting under
    other jitted functions work the same. Threads may call it at once: a program is
    compiled once, by the first call of its structure, while the others wait for it."""

    def __init__(self, fn: Callable, maxsize: int = MAX_PROGRAMS):
        if maxsize < 1:
            raise ValueError(f"maxsize must be at least 1, got {maxsize}")
        self.fn, self.maxsize = fn, int(maxsize)
        self._programs: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        functools.update_wrapper(self, fn)

    def _compile(self, static) -> Callable:
        """A jitted function of the dynamic arguments, with `static` bound. It is a new
        function object per structure: jax keys its caches on it, so dropping it frees
        the program (equinox's filter_jit shares one for all)."""
        outputs = {}

        def run(dynamic):
            args, kwargs = eqx.combine(dynamic, static)
            out, outputs["static"] = eqx.partition(self.fn(*args, **kwargs), eqx.is_array)
            return out

        jitted = jax.jit(run)
        # jit does not serialise compiles: two threads calling a new program at once would
        # both trace and compile it
        first, compiled = threading.Lock(), threading.Event()

        def call(dynamic):
            if compiled.is_set():
                out = jitted(dynamic)
            else:
                with first:
                    out = jitted(dynamic)
                    compiled.set()
            return eqx.combine(out, outputs["static"])

        return call

    def __call__(self, *args, **kwargs):
        dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
        key = _structure(args, kwargs)
        with self._lock:
            program = self._programs.get(key)
            if program is None:
                program = self._programs[key] = self._compile(static)
                while len(self._programs) > self.maxsize:
                    self._programs.popitem(last=False)
            else:
                self._programs.move_to_end(key)
        return program(dynamic)

    @property
    def n_programs(self) -> int:
        """Argument structures whose compiled programs are kept now."""
        return len(self._programs)

    def clear(self) -> None:
        """Drop every compiled program."""
        self._programs.clear()


def lru_jit(fn: Callable | None = None, *, maxsize: int = MAX_PROGRAMS):
    """Decorator: `LRUJit(fn, maxsize)`; usable bare (`@lru_jit`) or with `maxsize`."""
    if fn is None:
        return lambda f: LRUJit(f, maxsize)
    return LRUJit(fn, maxsize)


def to_device(a, dtype=None) -> jax.Array:
    """`jnp.asarray` for host data (NumPy arrays, lists, numbers), without compiling anything.

    jnp.asarray copies a NumPy array through a small program compiled for its shape and
    dtype (10–50 ms each time a new mesh brings new shapes: about 1 s for the ~40 arrays of
    a scene); a transfer needs none. jax arrays and tracers go to jnp.asarray as they are."""
    if isinstance(a, (jax.Array, jax.core.Tracer)):
        return jnp.asarray(a, dtype)
    host = np.asarray(a, dtype=dtype)
    return jax.device_put(host.astype(jax.dtypes.canonicalize_dtype(host.dtype), copy=False))


CACHE_VARIABLE = "CLOTHJAX_CACHE"
"""Environment variable naming the directory of the persistent compilation cache, or `off`."""

CACHE_MIN_COMPILE_SECONDS = 0.0
"""Programs that compile faster than this are not written to the persistent cache. Zero,
so every program is: the ~450 small eager operations of a demo compile in 21 ms each on average and load in
far less (with 0.5 s here, the demo's second run took 188 s; with 0, 150 s; 13 MB on disk)."""

_OFF = ("", "0", "off", "no", "false", "none")


def cache_directory() -> Path | None:
    """Where compiled programs are kept between processes: `$CLOTHJAX_CACHE` if set (None if
    it says off, 0, no, false or none), else `$XDG_CACHE_HOME/clothjax/jax` (by default
    `~/.cache/clothjax/jax`)."""
    value = os.environ.get(CACHE_VARIABLE)
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "clothjax" / "jax"


def persistent_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on jax's persistent compilation cache in `path` (default `cache_directory()`)
    and return it; None, and nothing changed, if the cache is turned off
    (`CLOTHJAX_CACHE=off`) or jax's own cache directory is already set (by the user's
    `JAX_COMPILATION_CACHE_DIR` or configuration, which wins). Programs compiled in under
    `CACHE_MIN_COMPILE_SECONDS` are not stored."""
    if jax.config.jax_compilation_cache_dir:
        return None
    path = cache_directory() if path is None else Path(path)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # an unwritable cache only costs the compilations it would have saved
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)
    return path
