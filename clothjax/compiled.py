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
gradient and fit programs instead of compiling them again. The solvers' host functions are
FFI targets (`clothjax.hostcall`) so that the programs calling them can be cached at all.

jax still traces and lowers a program before it can look it up in that cache: in a second
demo about 15 s of its 65. So `lru_jit` also saves each program it runs at top level as a
serialised `jax.export` module (`SavedPrograms`, beside jax's cache), named by a digest of
everything the program is built from: the function, the static arguments' pickled values,
the array arguments' shapes and dtypes, the source of clothjax and fitting and their
module-level settings, the versions of Python, jax and its companions, the jax options that
change a trace, and the backend. A later process loads it instead of tracing. Calls under `jax.grad`, `jax.vmap` or another jit, and functions whose
static arguments are not plain data of these packages (a user's own function, a lambda),
are traced as before.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import io
import os
import pickle
import sys
import tempfile
import threading
import types
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import hostcall

MAX_PROGRAMS = 12
"""Argument structures (mesh topologies, in practice) whose programs one function keeps."""


def _structure(args, kwargs):
    """A hashable key of what a compiled program depends on: the tree structure, the arrays'
    shapes, dtypes and weak types, and every other leaf's value."""
    leaves, treedef = jax.tree.flatten((args, kwargs))
    return treedef, tuple(_describe(leaf) if eqx.is_array(leaf) else leaf for leaf in leaves)


class LRUJit:
    """`eqx.filter_jit(fn)` that keeps the compiled programs of the `maxsize` most recently
    used argument structures. Array leaves (jax and NumPy) are traced, every other leaf is
    static, as with `eqx.filter_jit`; calls, `jax.grad`, `jax.vmap` and nesting under
    other jitted functions work the same. Threads may call it at once: a program is
    compiled once, by the first call of its structure, while the others wait for it.
    `saved`: where its programs are kept between processes (default `SAVED`, beside jax's
    compilation cache; `SavedPrograms(keep=False)` keeps none)."""

    def __init__(self, fn: Callable, maxsize: int = MAX_PROGRAMS, saved: SavedPrograms | None = None):
        if maxsize < 1:
            raise ValueError(f"maxsize must be at least 1, got {maxsize}")
        self.fn, self.maxsize = fn, int(maxsize)
        self.saved = SAVED if saved is None else saved
        self._programs: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        functools.update_wrapper(self, fn)

    def _compile(self, static) -> Callable:
        """A jitted function of the dynamic arguments, with `static` bound. It is a new
        function object per structure: jax keys its caches on it, so dropping it frees
        the program (equinox's filter_jit shares one for all). Called at top level, it
        runs the program saved on disk for this structure (`SavedPrograms`), saving it first
        if there is none."""
        outputs = {}

        def run(dynamic):
            args, kwargs = eqx.combine(dynamic, static)
            out, outputs["static"] = eqx.partition(self.fn(*args, **kwargs), eqx.is_array)
            return out

        jitted = jax.jit(run)
        ready = {}  # concrete or not -> the program that ran such a call (and so is compiled)
        # jit does not serialise compiles: two threads calling a new program at once would
        # both trace and compile it
        first = threading.Lock()

        def call(dynamic):
            concrete = _concrete(dynamic)
            program = ready.get(concrete)
            if program is None:
                with first:
                    program = ready.get(concrete)
                    if program is None:
                        program = (concrete and self.saved.program(self.fn, run, outputs, static, dynamic)) or jitted
                        out = program(dynamic)
                        ready[concrete] = program
                        return eqx.combine(out, outputs["static"])
            return eqx.combine(program(dynamic), outputs["static"])

        def precompile(dynamic):
            with first:  # a call of the same structure meanwhile waits for this compile
                if ready.get(True) is None:
                    program = self.saved.program(self.fn, run, outputs, static, dynamic) or jitted
                    if isinstance(program, _SavedProgram):
                        program.compile(dynamic)
                    else:
                        program.lower(dynamic).compile()
                    ready[True] = program

        call.precompile = precompile
        return call

    def _program(self, args, kwargs) -> tuple[Callable, object]:
        """The program of these arguments' structure (made if there is none yet, the least
        recently used dropped past `maxsize`), and their dynamic part."""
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
        return program, dynamic

    def __call__(self, *args, **kwargs):
        program, dynamic = self._program(args, kwargs)
        return program(dynamic)

    def precompile(self, *args, **kwargs) -> None:
        """Compile (or load) the program of these arguments' structure, without running it:
        for another thread to do while this one runs another program (XLA compiles on one
        core). A call of the same structure then runs it at once, or, if it comes while the
        compile is under way, waits for it. The arguments are values, not tracers; only their
        shapes, dtypes and static parts matter."""
        program, dynamic = self._program(args, kwargs)
        program.precompile(dynamic)

    @property
    def n_programs(self) -> int:
        """Argument structures whose compiled programs are kept now."""
        return len(self._programs)

    def clear(self) -> None:
        """Drop every compiled program."""
        self._programs.clear()


def _concrete(tree) -> bool:
    """Whether every leaf is a value (no tracer: not under grad, vmap or another jit)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(tree))


TRUSTED_PACKAGES = frozenset({"clothjax", "fitting", "jax", "jaxlib", "equinox", "lineax", "optimistix",
                              "diffrax", "numpy", "builtins", "math", "operator", "functools", "collections",
                              "typing", "jaxtyping", "copyreg", "_operator", "_functools"})
"""Packages whose functions and classes may be named in a saved program's key: their code is
in the key (clothjax's and fitting's source, the others' versions), a user's is not."""

_COMPANIONS = ("jax", "jaxlib", "equinox", "lineax", "optimistix", "diffrax", "jaxtyping", "numpy", "scipy",
               "cvxopt")

_TRACE_OPTIONS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion",
                  "jax_numpy_rank_promotion", "jax_default_prng_impl", "jax_threefry_partitionable",
                  "jax_debug_nans", "jax_debug_infs", "jax_disable_jit")
"""jax options that change what a trace produces: part of a saved program's key."""


class _Untrusted(pickle.PicklingError):
    pass


class _KeyPickler(pickle.Pickler):
    """Pickles a program's static arguments for its key, refusing functions and classes from
    outside `TRUSTED_PACKAGES` (their code could change without the key changing)."""

    def reducer_override(self, obj):
        if isinstance(obj, (type, types.FunctionType, types.BuiltinFunctionType, types.MethodType)):
            module = getattr(obj, "__module__", None) or ""
            if module.split(".")[0] not in TRUSTED_PACKAGES:
                raise _Untrusted(f"{obj!r} is from {module or 'an unknown module'}")
        return NotImplemented


def _settings() -> tuple:
    """The module-level numbers, strings and flags of clothjax and fitting as they are now
    (a script may change one, e.g. `fitting.terms.QUANTILES`, before its programs are traced)."""
    plain = (bool, int, float, str, bytes, type(None))
    found = []
    for name, module in sorted(sys.modules.items()):
        if name.split(".")[0] in ("clothjax", "fitting") and module is not None:
            for key, value in sorted(vars(module).items()):
                if not key.startswith("__") and (type(value) in plain or (
                        type(value) is tuple and all(type(v) in plain for v in value))):
                    found.append((name, key, value))
    return tuple(found)


@functools.cache
def _code_digest() -> bytes:
    """A digest of what traces depend on besides a program's arguments: the source of clothjax
    and fitting, and the versions of Python, jax and its companions."""
    h = hashlib.blake2b(digest_size=16)
    h.update(sys.version.encode())
    for package in ("clothjax", "fitting"):
        spec = importlib.util.find_spec(package)
        roots = [] if spec is None or spec.submodule_search_locations is None else spec.submodule_search_locations
        for root in roots:
            for path in sorted(Path(root).rglob("*.py")):
                h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    for name in _COMPANIONS:
        try:
            h.update(f"{name}={importlib.metadata.version(name)};".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{name}=none;".encode())
    return h.digest()


def _describe(leaf):
    """What a compiled program knows of an array argument: its shape, dtype and weak type."""
    return (tuple(leaf.shape), str(leaf.dtype), bool(getattr(leaf, "weak_type", False)))


class SavedPrograms:
    """Programs of `lru_jit` functions saved between processes as serialised `jax.export`
    modules, in `<jax's compilation cache>/exported` (nothing is saved while that cache is
    off). A program's file is named by the digest of what it is built from (module doc);
    its compiled code comes from jax's own cache."""

    SUBDIRECTORY = "exported"

    def __init__(self, directory: str | os.PathLike | None = None, *, keep: bool = True):
        """`directory`: where to keep the programs; by default `exported` in jax's compilation
        cache directory at the time of each save (none while that cache is off). `keep=False`:
        keep none (every program is traced, as by `jax.jit`)."""
        self._directory, self.keep = directory, keep
        self.loaded = self.saved = self.refused = 0

    def directory(self) -> Path | None:
        """Where programs are kept now, or None."""
        if not self.keep:
            return None
        if self._directory is not None:
            return Path(self._directory)
        root = jax.config.jax_compilation_cache_dir
        return None if not root else Path(root) / self.SUBDIRECTORY

    def key(self, fn: Callable, static, dynamic) -> str | None:
        """The digest naming the program of fn at these arguments, or None if fn or its static
        arguments cannot be named safely (see `_KeyPickler`): fn must be a module-level
        function of `TRUSTED_PACKAGES`, named by its module and name (clothjax's and
        fitting's source is in the key); a bound method, a partial, a lambda, a local
        function or a callable object is refused."""
        module, qualname = getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)
        if (not isinstance(module, str) or not isinstance(qualname, str) or "<" in qualname
                or isinstance(fn, (types.MethodType, functools.partial))
                or module.split(".")[0] not in TRUSTED_PACKAGES):
            return None  # its code, or the object it is bound to, is not in the key
        name = f"{module}.{qualname}"
        buffer = io.BytesIO()
        options = tuple((option, str(getattr(jax.config, option, None))) for option in _TRACE_OPTIONS)
        backend = (jax.default_backend(), jax.devices()[0].device_kind)
        try:
            _KeyPickler(buffer, protocol=5).dump((name, options, backend,
                                                  _settings(), static, jax.tree.map(_describe, dynamic)))
        except Exception:  # not plain data of trusted packages (a local function, a user's class)
            return None
        return hashlib.blake2b(_code_digest() + buffer.getvalue(), digest_size=20).hexdigest()

    def program(self, fn: Callable, run: Callable, outputs: dict, static, dynamic) -> Callable | None:
        """A callable of `dynamic` running the saved program of fn (saving it first), with
        `outputs["static"]` set to its non-array outputs; None where none can be saved."""
        directory = self.directory()
        key = None if directory is None else self.key(fn, static, dynamic)
        if key is None:
            self.refused += 1
            return None
        path = directory / f"{key}.bin"
        leaves, in_tree = jax.tree.flatten(dynamic)
        try:
            exported, out_skeleton, outputs["static"] = pickle.loads(path.read_bytes())
            exported = jax.export.deserialize(exported)
            self.loaded += 1
        except Exception:  # none yet, or a file cut short or from another version: trace it
            exported, out_skeleton = self._save(path, run, outputs, in_tree, leaves)
            if exported is None:
                return None
        out_tree = jax.tree.structure(out_skeleton)
        # every argument on the one device, committed or not: without in_shardings jit keys
        # its cache on commitment too, and a call whose start shape came out of another
        # program (committed) compiled the whole program again (17 s for a 2 cm skirt)
        flat = jax.jit(exported.call, in_shardings=jax.sharding.SingleDeviceSharding(jax.devices()[0]))
        return _SavedProgram(flat, out_tree)

    def _save(self, path: Path, run: Callable, outputs: dict, in_tree, leaves):
        """Export run (traced once, here) for these leaves and write it; (exported, the
        outputs' tree as a skeleton of ints), or (None, None) where jax cannot export it."""
        def flat_run(*flat):
            out = run(jax.tree.unflatten(in_tree, flat))
            flat_out, tree["out"] = jax.tree.flatten(out)
            return flat_out

        tree = {}
        checks = [jax.export.DisabledSafetyCheck.custom_call(name) for name in sorted(hostcall.TARGETS)]
        try:
            exported = jax.export.export(jax.jit(flat_run), disabled_checks=checks)(
                *[jax.ShapeDtypeStruct(np.shape(x), jnp.result_type(x), weak_type=_describe(x)[2]) for x in leaves])
        except Exception:
            self.refused += 1
            return None, None
        out_skeleton = jax.tree.unflatten(tree["out"], list(range(tree["out"].num_leaves)))
        try:
            data = pickle.dumps((exported.serialize(), out_skeleton, outputs["static"]), protocol=5)
        except Exception:  # outputs that cannot be kept: still run the export in this process
            return exported, out_skeleton
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=path.parent, prefix=path.stem, suffix=".tmp", delete=False) as f:
                f.write(data)
            os.replace(f.name, path)  # whole or not at all, also with other processes writing it
            self.saved += 1
        except OSError:
            pass  # an unwritable cache only costs the traces it would have saved
        return exported, out_skeleton


class _SavedProgram:
    """A saved program, callable on the dynamic arguments; `compile(dynamic)` compiles it for
    those arguments without running it (`LRUJit.precompile`)."""

    def __init__(self, flat: Callable, out_tree):
        self.flat, self.out_tree = flat, out_tree

    def __call__(self, dynamic):
        return jax.tree.unflatten(self.out_tree, self.flat(*jax.tree.leaves(dynamic)))

    def compile(self, dynamic) -> None:
        self.flat.lower(*jax.tree.leaves(dynamic)).compile()


SAVED = SavedPrograms()
"""The saved programs of this process's `lru_jit` functions (counts of loaded, saved, refused)."""


def lru_jit(fn: Callable | None = None, *, maxsize: int = MAX_PROGRAMS, saved: SavedPrograms | None = None):
    """Decorator: `LRUJit(fn, maxsize, saved)`; usable bare (`@lru_jit`) or with arguments."""
    if fn is None:
        return lambda f: LRUJit(f, maxsize, saved)
    return LRUJit(fn, maxsize, saved)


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
