"""Host functions that compiled programs call by name, so that jax can cache those programs.

The equilibrium solver factorises on the host (LAPACK's banded Cholesky, CHOLMOD). Called
through `jax.pure_callback` or `jax.experimental.buffer_callback`, a host function is a
Python object of this process baked into the program, and jax's persistent compilation
cache refuses to store any program that holds one: every settle, gradient and fit would
compile again in every new process (most of a first `clothjax demo`).

A function registered here is an XLA FFI target instead: a fixed name in the program,
resolved when the program is loaded, to a C entry point (a `ctypes` trampoline) that calls
the Python function with NumPy views of XLA's own buffers (no copies). Programs that call
it are cached like any other. Register at import time of the module that defines the
function, so that the name resolves in every process that can run the program.

The handler speaks the XLA FFI C API (`xla/ffi/api/c_api.h`, API 0.x): it answers the
registry's metadata query and runs the function at the execute stage; an exception in the
function becomes an FFI error, which jax raises as a runtime error naming the target.

What a host function works on is named in the program by data, never by a Python object:
`Interned` host-side objects by a digest of what they were built from (the same in every
process), `Callbacks` (the caller's own Python functions) by a token.
"""

from __future__ import annotations

import ctypes
import hashlib
import itertools
import traceback
import weakref
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import jax
import numpy as np

_API_MAJOR, _API_MINOR = 0, 1
"""The FFI API version the handler declares: the struct fields it reads exist since 0.1."""

_METADATA_EXTENSION = 1  # XLA_FFI_Extension_Metadata
_EXECUTE = 3  # XLA_FFI_ExecutionStage_EXECUTE
_INTERNAL_ERROR = 13  # XLA_FFI_Error_Code_INTERNAL

_DTYPES = {1: np.bool_, 4: np.int32, 5: np.int64, 6: np.uint8, 11: np.float32, 12: np.float64}
"""XLA_FFI_DataType codes of the buffers a host function may take."""


class _ExtensionBase(ctypes.Structure):
    pass


_ExtensionBase._fields_ = [("struct_size", ctypes.c_size_t), ("type", ctypes.c_int),
                           ("next", ctypes.POINTER(_ExtensionBase))]


class _ApiVersion(ctypes.Structure):
    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p),
                ("major_version", ctypes.c_int), ("minor_version", ctypes.c_int)]


class _Metadata(ctypes.Structure):
    _fields_ = [("struct_size", ctypes.c_size_t), ("api_version", _ApiVersion), ("traits", ctypes.c_uint32),
                ("state_type_id", ctypes.c_int64)]


class _MetadataExtension(ctypes.Structure):
    _fields_ = [("extension_base", _ExtensionBase), ("metadata", ctypes.POINTER(_Metadata))]


class _Buffer(ctypes.Structure):
    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p), ("dtype", ctypes.c_int),
                ("data", ctypes.c_void_p), ("rank", ctypes.c_int64), ("dims", ctypes.POINTER(ctypes.c_int64))]


class _Buffers(ctypes.Structure):  # XLA_FFI_Args and XLA_FFI_Rets share this layout
    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p), ("size", ctypes.c_int64),
                ("types", ctypes.POINTER(ctypes.c_int)), ("buffers", ctypes.POINTER(ctypes.c_void_p))]


class _Attrs(ctypes.Structure):
    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p), ("size", ctypes.c_int64),
                ("types", ctypes.c_void_p), ("names", ctypes.c_void_p), ("attrs", ctypes.c_void_p)]


class _CallFrame(ctypes.Structure):
    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.POINTER(_ExtensionBase)),
                ("api", ctypes.c_void_p), ("ctx", ctypes.c_void_p), ("stage", ctypes.c_int), ("args", _Buffers),
                ("rets", _Buffers), ("attrs", _Attrs), ("future", ctypes.c_void_p)]


class _ErrorCreateArgs(ctypes.Structure):
    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p), ("message", ctypes.c_char_p),
                ("errc", ctypes.c_int)]


class _ApiHead(ctypes.Structure):
    """The start of XLA_FFI_Api, up to its first function (XLA_FFI_Error_Create)."""

    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p), ("api_version", _ApiVersion),
                ("internal_api", ctypes.c_void_p),
                ("error_create", ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.POINTER(_ErrorCreateArgs)))]


_HANDLER = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.POINTER(_CallFrame))


def _array(address: int) -> np.ndarray:
    """A NumPy view of an FFI buffer (row-major, XLA's default layout)."""
    buffer = _Buffer.from_address(address)
    shape = tuple(int(buffer.dims[i]) for i in range(buffer.rank))
    dtype = np.dtype(_DTYPES[buffer.dtype])
    size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size == 0:
        return np.zeros(shape, dtype)
    raw = (ctypes.c_char * size).from_address(buffer.data)
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def _error(api: int, message: str) -> int:
    head = _ApiHead.from_address(api)
    args = _ErrorCreateArgs(ctypes.sizeof(_ErrorCreateArgs), None, message.encode(), _INTERNAL_ERROR)
    return head.error_create(ctypes.byref(args))


class HostFunction:
    """A Python function registered as the XLA FFI target `name` (see the module's doc).

    `function(args, results)` gets the call's operands and results as NumPy arrays (the
    results writable, to be filled in place) and returns nothing. Make one per name and
    keep it for the process's life (a module-level name): XLA keeps calling its handler."""

    def __init__(self, name: str, function: Callable[[Sequence[np.ndarray], Sequence[np.ndarray]], None]):
        self.name, self.function = name, function
        self._handler = _HANDLER(self._handle)  # kept alive: XLA holds only the C pointer
        jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(self._handler), platform="cpu")
        TARGETS.add(name)

    def _handle(self, frame_pointer) -> int | None:
        frame = frame_pointer.contents
        extension = frame.extension_start
        if extension and extension.contents.type == _METADATA_EXTENSION:
            metadata = ctypes.cast(extension, ctypes.POINTER(_MetadataExtension)).contents.metadata.contents
            metadata.api_version.major_version, metadata.api_version.minor_version = _API_MAJOR, _API_MINOR
            metadata.traits = 0
            return None
        if frame.stage != _EXECUTE:
            return None
        try:
            args = [_array(frame.args.buffers[i]) for i in range(frame.args.size)]
            results = [_array(frame.rets.buffers[i]) for i in range(frame.rets.size)]
            self.function(args, results)
            return None
        except BaseException as e:  # an exception must not unwind into XLA's C++ frames
            try:
                return _error(frame.api, f"{self.name}: {type(e).__name__}: {e}\n{traceback.format_exc()}")
            except BaseException:  # no error to hand back: say so, rather than crash the process
                traceback.print_exc()
                return None

    def __call__(self, results, *args, vmap_method: str = "sequential", has_side_effect: bool = False):
        """Call the function inside a traced program: `results` are the result shapes
        (`jax.ShapeDtypeStruct`, or a tuple of them, or () for none), `args` the operands.
        Under `vmap`, one call per batch member (`vmap_method`). A call whose results are
        not used (a report) needs `has_side_effect`, or XLA drops it."""
        return jax.ffi.ffi_call(self.name, results, vmap_method=vmap_method, has_side_effect=has_side_effect)(*args)


def digest(*parts) -> int:
    """A 63-bit digest of integer arrays (or scalars), the same in every process: the name by
    which a compiled program refers to a host-side object built from them."""
    h = hashlib.blake2b(digest_size=8)
    for part in parts:
        h.update(np.asarray(part, np.int64).tobytes())
    return int.from_bytes(h.digest(), "little") >> 1


TARGETS: set[str] = set()
"""Names of the FFI targets registered here (programs calling them may be saved and loaded:
`clothjax.compiled`)."""

T = TypeVar("T")


class Interned(Generic[T]):
    """Host-side objects (a sparsity pattern, a cloth's neighbourhoods) by digest: one per
    digest, kept as long as something else (a scene) holds it, and found again by the host
    function from the digest a compiled program passes it."""

    def __init__(self, what: str):
        self.what = what
        self._objects: weakref.WeakValueDictionary = weakref.WeakValueDictionary()

    def get(self, key: int, make: Callable[[], T]) -> T:
        """The object of `key`, made by `make()` if there is none yet."""
        found = self._objects.get(key)
        if found is None:
            found = self._objects[key] = make()
        return found

    def __getitem__(self, key) -> T:
        found = self._objects.get(int(key))
        if found is None:
            raise RuntimeError(f"a compiled program names a {self.what} this process has not built "
                               "(build the scene before running its program)")
        return found


class Callbacks:
    """Python functions that compiled programs name by a token (an operand), so that one
    program serves every function (a function baked into a program would be a compile per
    function, and keep the program out of the persistent cache)."""

    def __init__(self):
        self._by_token: dict[int, Callable] = {}
        self._tokens = itertools.count()

    def add(self, function: Callable) -> int:
        token = next(self._tokens)
        self._by_token[token] = function
        return token

    def discard(self, token: int | None) -> None:
        self._by_token.pop(token, None)

    def __getitem__(self, token) -> Callable:
        return self._by_token[int(token)]


__all__ = ["Callbacks", "HostFunction", "Interned", "digest"]
