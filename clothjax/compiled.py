"""Compiled programs kept within bounds: a least-recently-used cache of `eqx.filter_jit`.

jax keeps every program it compiles for as long as the jitted function lives, and each
holds memory and about 2,000 memory mappings (a fit's about 9,000): a process that fits
strips of many mesh sizes would run into Linux's `vm.max_map_count` (65,530) after a few
dozen and abort. `lru_jit` compiles like `eqx.filter_jit` but keeps the programs of at
most `maxsize` argument structures (shapes, dtypes, static values), dropping the least
recently used one's, which frees its memory and mappings.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable

import equinox as eqx
import jax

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
    other jitted functions work the same."""

    def __init__(self, fn: Callable, maxsize: int = MAX_PROGRAMS):
        if maxsize < 1:
            raise ValueError(f"maxsize must be at least 1, got {maxsize}")
        self.fn, self.maxsize = fn, int(maxsize)
        self._programs: OrderedDict = OrderedDict()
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

        def call(dynamic):
            out = jitted(dynamic)
            return eqx.combine(out, outputs["static"])

        return call

    def __call__(self, *args, **kwargs):
        dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
        key = _structure(args, kwargs)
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
