"""A restricted unpickler for RLBench's ``low_dim_obs.pkl`` and friends: a security boundary.

A pickle is a small program: any global it names is imported and may be called, so
``pickle.load`` on a downloaded dataset can run arbitrary code. :func:`safe_load` resolves only
the globals RLBench's files need, each mapped to our own stand-in or to a checked wrapper:

- ``rlbench.backend.observation.Observation`` -> :class:`RLBenchObservation`
- ``rlbench.demo.Demo`` -> :class:`RLBenchDemo`
- numpy's array/scalar/dtype reconstruction (numpy 1.x ``numpy.core`` and 2.x ``numpy._core``
  spellings), wrapped so they only ever build plain ndarrays;
- a handful of inert builtins (``set``, ``frozenset``, ``complex``, ...).

Every other global is refused with :class:`UnsafePickleError` before anything is called.

Resources are bounded too, because a pickle of a few hundred bytes can ask for gigabytes:
the file is scanned (:func:`check_pickle_ops`) before loading for memo indices and object
sizes past :data:`LIMITS`; the allowed callables refuse sizes past them (``bytearray(10**10)``,
``set(range(10**10))``, ``_frombuffer`` of an integer, huge array shapes); and everything the
pickle can reach is immutable (the callables are frozen wrappers, the record classes refuse
attribute changes), so one file cannot change how the next one loads. The importer also runs
the whole load in a child process with memory and time limits (:mod:`.sandbox`).
"""

from __future__ import annotations

import io
import math
import pickle
import pickletools
import reprlib
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.decompose.importers.exceptions import RLBenchImportError, UnsafePickleError


@dataclass(frozen=True, kw_only=True)
class PickleLimits:
    """What one untrusted pickle may ask for (RLBench's own files stay far below)."""

    max_file_bytes: int = 512 * 1024**2
    max_bytes: int = 256 * 1024**2  # one bytes / str / bytearray object, one array's data
    max_items: int = 1_000_000  # one container built by an allowed callable
    max_memo: int = 1_000_000  # the largest memo index (the unpickler allocates up to it)


LIMITS = PickleLimits()

_BRIEF = reprlib.Repr()
_BRIEF.maxlevel, _BRIEF.maxlist, _BRIEF.maxtuple, _BRIEF.maxdict = 3, 6, 6, 6
_BRIEF.maxset = _BRIEF.maxfrozenset = _BRIEF.maxdeque = _BRIEF.maxarray = 6
_BRIEF.maxstring = _BRIEF.maxother = _BRIEF.maxlong = 60


def brief(obj: Any) -> str:
    """A bounded repr of untrusted data: a few levels, a few items each, at most ~200 characters.

    Plain ``repr`` of a small self-referencing or deeply shared pickle can take forever.
    """
    try:
        text = _BRIEF.repr(obj)
    except Exception as e:  # a stand-in's odd attribute, a recursion limit
        text = f"<{type(obj).__name__} ({type(e).__name__} in repr)>"
    return text if len(text) <= 200 else text[:197] + "..."


class _FrozenClass(type):
    """Metaclass of the record stand-ins: a pickle's BUILD cannot set attributes on them."""

    def __setattr__(cls, name: str, value: Any) -> None:
        raise UnsafePickleError(f"refused to change {cls.__name__}.{name}: record classes are read-only")

    def __delattr__(cls, name: str) -> None:
        raise UnsafePickleError(f"refused to delete {cls.__name__}.{name}: record classes are read-only")


class _StandIn(metaclass=_FrozenClass):
    """Holds an unpickled object's attributes; never runs code of the original class."""

    _rlbench_name: tuple[str, str] = ("", "")

    def __setstate__(self, state: Any) -> None:
        # Objects pickled with __slots__ arrive as (dict, slots); merge both, keep plain data.
        if isinstance(state, tuple) and len(state) == 2:
            merged = dict(state[0] or {})
            merged.update(state[1] or {})
            state = merged
        if not isinstance(state, dict):
            raise UnsafePickleError(
                f"{'.'.join(self._rlbench_name)} state must be a dict of attributes, "
                f"got {type(state).__name__}"
            )
        for key in state:
            if not isinstance(key, str):
                raise UnsafePickleError(f"attribute names must be strings, got {brief(key)}")
        self.__dict__.update(state)

    def __getstate__(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def __getattr__(self, name: str) -> Any:
        # Older RLBench versions lack some attributes (misc, overhead_*): read them as None.
        if name.startswith("__"):
            raise AttributeError(name)
        return None


class RLBenchObservation(_StandIn):
    """Stand-in for ``rlbench.backend.observation.Observation`` (attributes as RLBench names them:
    ``gripper_pose`` xyz + xyzw, ``gripper_open``, ``joint_positions``, ``joint_velocities``,
    ``misc``, ``<camera>_rgb/_depth/_mask`` ...)."""

    _rlbench_name = ("rlbench.backend.observation", "Observation")

    def __init__(self, **attributes: Any) -> None:
        self.__dict__.update(attributes)


class RLBenchDemo(_StandIn):
    """Stand-in for ``rlbench.demo.Demo``: a sequence of :class:`RLBenchObservation`."""

    _rlbench_name = ("rlbench.demo", "Demo")

    def __init__(self, observations: list[RLBenchObservation], random_seed: Any = None) -> None:
        self._observations = list(observations)
        self.random_seed = random_seed
        self.num_reset_attempts = None

    @property
    def observations(self) -> list[Any]:
        obs = self.__dict__.get("_observations")
        if obs is None:
            raise UnsafePickleError("the pickled Demo has no _observations list")
        return list(obs)

    def __len__(self) -> int:
        return len(self.observations)

    def __getitem__(self, i: int) -> Any:
        return self.observations[i]

    def __iter__(self) -> Iterator[Any]:
        return iter(self.observations)

    def restore_state(self) -> None:
        """Restore numpy's global RNG state, as RLBench's ``Demo.restore_state`` does, so that
        ``TaskEnvironment.reset_to_demo`` rebuilds this episode's scene."""
        if self.random_seed is None:
            raise RLBenchImportError("this Demo has no random_seed; it cannot be replayed with reset_to_demo")
        np.random.set_state(self.random_seed)


STAND_INS: dict[tuple[str, str], type[_StandIn]] = {
    RLBenchObservation._rlbench_name: RLBenchObservation,
    RLBenchDemo._rlbench_name: RLBenchDemo,
}


# -- allowed callables, checked and frozen -------------------------------------------------
class _Checked:
    """An allowed global as the pickle sees it: callable, with no attribute it can change."""

    __slots__ = ("_fn", "_name")

    def __init__(self, fn: Callable[..., Any], name: str):
        object.__setattr__(self, "_fn", fn)
        object.__setattr__(self, "_name", name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._fn(*args, **kwargs)

    def __setattr__(self, name: str, value: Any) -> None:
        raise UnsafePickleError(f"refused to change {self._name}.{name}: the allow-list is read-only")

    def __delattr__(self, name: str) -> None:
        raise UnsafePickleError(f"refused to delete {self._name}.{name}: the allow-list is read-only")

    def __reduce__(self) -> Any:
        raise UnsafePickleError(f"{self._name} cannot be pickled")

    def __repr__(self) -> str:
        return f"<allowed {self._name}>"


class _Token:
    """``numpy.ndarray`` / ``builtins.object`` as arguments only: the pickle gets a token, so
    NEWOBJ cannot call ``ndarray.__new__`` with a shape of its choosing."""

    __slots__ = ("_name",)

    def __init__(self, name: str):
        object.__setattr__(self, "_name", name)

    def __setattr__(self, name: str, value: Any) -> None:
        raise UnsafePickleError(f"refused to change {self._name}.{name}: the allow-list is read-only")

    def __repr__(self) -> str:
        return f"<allowed {self._name}>"


_NDARRAY = _Token("numpy.ndarray")
_OBJECT = _Token("builtins.object")


def _too_big(what: str, n: int, limit: int) -> UnsafePickleError:
    return UnsafePickleError(
        f"refused {what} of {n} (the limit is {limit}): a pickle this small cannot hold it; "
        "the file may be a decompression bomb"
    )


def _check_len(what: str, obj: Any, limit: int | None = None) -> None:
    limit = LIMITS.max_items if limit is None else limit
    try:
        n = len(obj)
    except Exception:
        raise UnsafePickleError(f"{what} needs a sized container, got {type(obj).__name__}") from None
    if n > limit:
        raise _too_big(what, n, limit)


def _array_bytes(shape: Any, dtype: np.dtype) -> int:
    if isinstance(shape, int) and not isinstance(shape, bool):
        shape = (shape,)
    if not isinstance(shape, tuple) or not all(
        isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape
    ):
        raise UnsafePickleError(f"a numpy shape must be a tuple of non-negative ints, got {brief(shape)}")
    if len(shape) > 32:
        raise UnsafePickleError(f"a numpy shape has at most 32 dimensions, got {len(shape)}")
    n = math.prod(shape) * max(dtype.itemsize, 1)
    if n > LIMITS.max_bytes:
        raise _too_big("an array of bytes", n, LIMITS.max_bytes)
    return n


def _reconstruct(subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
    if subtype is not _NDARRAY:
        raise UnsafePickleError(f"numpy _reconstruct may only build numpy.ndarray, got {brief(subtype)}")
    # numpy writes _reconstruct(ndarray, (0,), b'b'): a typecode, replaced by BUILD's state.
    dt = (
        dtype
        if isinstance(dtype, np.dtype)
        else _dtype(dtype.decode("latin-1") if isinstance(dtype, bytes) else dtype)
    )
    _array_bytes(shape, dt)
    return np.ndarray.__new__(np.ndarray, shape, dt)


def _scalar(dtype: Any, data: Any = None) -> Any:
    if not isinstance(dtype, np.dtype):
        raise UnsafePickleError(f"numpy scalar needs a numpy.dtype, got {type(dtype).__name__}")
    try:
        from numpy._core.multiarray import scalar as np_scalar  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import scalar as np_scalar  # type: ignore[no-redef]
    return np_scalar(dtype, data) if data is not None else np_scalar(dtype)


def _frombuffer(buf: Any, dtype: Any, shape: Any, order: str) -> np.ndarray:
    dt = dtype if isinstance(dtype, np.dtype) else _dtype(dtype)
    if dt.hasobject:
        raise UnsafePickleError("numpy _frombuffer with an object dtype is refused")
    if order not in ("C", "F"):
        raise UnsafePickleError(f"numpy _frombuffer order must be 'C' or 'F', got {brief(order)}")
    if not isinstance(buf, bytes | bytearray | memoryview):
        # bytes(10**10) from an integer would allocate the bytes here.
        raise UnsafePickleError(f"numpy _frombuffer needs a bytes buffer, got {type(buf).__name__}")
    if _array_bytes(tuple(shape) if isinstance(shape, list) else shape, dt) != len(buf) and dt.itemsize:
        raise UnsafePickleError(
            f"numpy _frombuffer: {len(buf)} bytes do not fill shape {brief(shape)} of {dt}"
        )
    flat = np.frombuffer(bytes(buf), dtype=dt)
    return flat.reshape(tuple(shape), order=order).copy()  # type: ignore[call-overload]


def _dtype(obj: Any, align: bool = False, copy: bool = False) -> np.dtype:
    if not isinstance(obj, str) or len(obj) > 200:
        raise UnsafePickleError(f"numpy.dtype may only be built from a short type string, got {brief(obj)}")
    try:
        # Always a copy: a pickle's BUILD then sets the state of its own dtype, never of numpy's
        # shared float64 (which copy=False would hand out).
        dt = np.dtype(obj, align=bool(align), copy=True)
    except (TypeError, ValueError) as e:
        raise UnsafePickleError(f"numpy.dtype({brief(obj)}) is not a dtype: {str(e)[:100]}") from None
    if dt.itemsize > LIMITS.max_bytes:
        raise _too_big("a dtype of bytes", dt.itemsize, LIMITS.max_bytes)
    return dt


_TEXT_CODECS = ("latin1", "latin-1", "utf-8", "utf8", "ascii")


def _codecs_encode(text: Any, encoding: Any = "utf-8") -> bytes:
    # Protocol-2 pickles store bytes as _codecs.encode(str, 'latin1').
    if not isinstance(text, str) or encoding not in _TEXT_CODECS:
        raise UnsafePickleError(f"_codecs.encode is allowed only for text codecs, got {brief(encoding)}")
    return text.encode(encoding)


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    # Protocol 0/1 pickles build plain objects with copyreg._reconstructor(cls, object, None).
    if base is not _OBJECT or state is not None or cls not in STAND_INS.values():
        raise UnsafePickleError(
            f"copyreg._reconstructor is allowed only for RLBench records, got {brief(cls)}"
        )
    return cls.__new__(cls)


def _sized(what: str, make: Callable[..., Any]) -> Callable[..., Any]:
    """``make(*args)`` with at most one sized argument of at most LIMITS.max_items items."""

    def call(*args: Any) -> Any:
        if len(args) > 1:
            raise UnsafePickleError(f"{what} takes at most one argument, got {len(args)}")
        if args:
            _check_len(what, args[0])
        return make(*args)

    return call


def _bytearray(*args: Any) -> bytearray:
    # bytearray(b"..") or bytearray("..", "latin-1"); never bytearray(n), which allocates n bytes.
    if not args:
        return bytearray()
    data = args[0]
    if not isinstance(data, bytes | str):
        raise UnsafePickleError(f"bytearray may only copy bytes or text, got {type(data).__name__}")
    if len(args) > 2 or (isinstance(data, str) and (len(args) != 2 or args[1] not in _TEXT_CODECS)):
        raise UnsafePickleError("bytearray from text needs one text codec argument (latin-1)")
    _check_len("a bytearray", data, LIMITS.max_bytes)
    return bytearray(*args)


def _range(*args: Any) -> range:
    r = range(*args)
    _check_len("a range", r)
    return r


def _numpy_scalar_type(t: type) -> Callable[..., Any]:
    def call(*args: Any) -> Any:
        # np.float64(x) of a list would build an array of any size; scalars only.
        if len(args) > 1 or not all(
            isinstance(a, int | float | bool | str | bytes | np.generic) for a in args
        ):
            raise UnsafePickleError(f"numpy.{t.__name__} may only convert one scalar")
        if args and isinstance(args[0], str | bytes) and len(args[0]) > 100:
            raise UnsafePickleError(f"numpy.{t.__name__} of a {len(args[0])}-character text is refused")
        return t(*args)

    return call


_NUMPY_GLOBALS: dict[str, Any] = {
    "multiarray._reconstruct": _reconstruct,
    "multiarray.scalar": _scalar,
    "numeric._frombuffer": _frombuffer,
}
_PLAIN: dict[tuple[str, str], Any] = {
    ("numpy", "dtype"): _dtype,
    ("_codecs", "encode"): _codecs_encode,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("builtins", "set"): _sized("a set", set),
    ("builtins", "frozenset"): _sized("a frozenset", frozenset),
    ("builtins", "complex"): complex,
    ("builtins", "bytearray"): _bytearray,
    ("builtins", "slice"): slice,
    ("builtins", "range"): _range,
    ("collections", "OrderedDict"): _sized("an OrderedDict", OrderedDict),
}
for _prefix in ("numpy.core", "numpy._core"):
    for _dotted, _fn in _NUMPY_GLOBALS.items():
        _mod, _name = _dotted.split(".")
        _PLAIN[(f"{_prefix}.{_mod}", _name)] = _fn
# numpy scalar types appear as globals in some pickles (e.g. numpy.float64 in dtype reprs).
for _t in ("bool_", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64"):
    _PLAIN[("numpy", _t)] = _numpy_scalar_type(getattr(np, _t))
for _t in ("float16", "float32", "float64"):
    _PLAIN[("numpy", _t)] = _numpy_scalar_type(getattr(np, _t))

# What find_class hands out: frozen wrappers and tokens only, never a mutable function.
_ALLOWED: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): _NDARRAY,
    ("builtins", "object"): _OBJECT,  # only as copyreg._reconstructor's base
    **{k: _Checked(fn, f"{k[0]}.{k[1]}") for k, fn in _PLAIN.items()},
}
del _PLAIN


# -- a scan before loading ---------------------------------------------------------------------
_MEMO_OPS = {"PUT", "BINPUT", "LONG_BINPUT", "GET", "BINGET", "LONG_BINGET"}
_SIZED_ARGS = {
    "BINBYTES", "SHORT_BINBYTES", "BINBYTES8", "BYTEARRAY8", "BINUNICODE", "SHORT_BINUNICODE",
    "BINUNICODE8", "UNICODE", "STRING", "BINSTRING", "SHORT_BINSTRING",
}  # fmt: skip


def check_pickle_ops(data: bytes, limits: PickleLimits = LIMITS) -> None:
    """Refuse a pickle whose opcodes ask for more than ``limits`` (before the C unpickler, which
    would allocate a memo up to any index it is given). Linear in the file's size."""
    if len(data) > limits.max_file_bytes:
        raise _too_big("a pickle file of bytes", len(data), limits.max_file_bytes)
    try:
        for op, arg, _pos in pickletools.genops(data):
            if op.name in _MEMO_OPS and isinstance(arg, int) and not 0 <= arg <= limits.max_memo:
                raise _too_big("a memo index", arg, limits.max_memo)
            if op.name in _SIZED_ARGS and arg is not None and len(arg) > limits.max_bytes:
                raise _too_big("an object of bytes", len(arg), limits.max_bytes)
            if op.name == "STOP":
                return
    except UnsafePickleError:
        raise
    except Exception as e:  # truncated or garbled opcodes
        raise RLBenchImportError(f"not a readable pickle ({type(e).__name__}: {str(e)[:120]})") from None


_PY2_MODULES = {"copy_reg": "copyreg", "__builtin__": "builtins"}


def allowed_globals() -> list[str]:
    """Every ``module.name`` the restricted unpickler resolves (for error messages and docs)."""
    names = [f"{m}.{n}" for m, n in _ALLOWED] + [f"{m}.{n}" for m, n in STAND_INS]
    return sorted(names)


_ALLOWED_TEXT = ", ".join(allowed_globals())


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only RLBench record classes and numpy data (see module doc)."""

    def find_class(self, module: str, name: str) -> Any:
        module = _PY2_MODULES.get(module, module)  # protocol 0-2 pickles use Python 2 names
        key = (module, name)
        if key in STAND_INS:
            return STAND_INS[key]
        if key in _ALLOWED:
            return _ALLOWED[key]
        raise UnsafePickleError(
            f"refused to load global {str(module)[:80]}.{str(name)[:80]}: only RLBench records and numpy "
            f"data are allowed (allowed: {_ALLOWED_TEXT}). A pickle can run code; this file may be "
            "malicious or not an RLBench file."
        )

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"refused persistent id {brief(pid)}: RLBench pickles use none")


def safe_loads(data: bytes, limits: PickleLimits = LIMITS) -> Any:
    """Unpickle ``data`` with :class:`RestrictedUnpickler`, after :func:`check_pickle_ops`."""
    check_pickle_ops(data, limits)
    try:
        return RestrictedUnpickler(io.BytesIO(data)).load()
    except RLBenchImportError:
        raise
    except MemoryError:
        raise  # the import's child process reports it against its memory limit
    except RecursionError:
        raise RLBenchImportError("not a readable pickle: nested too deeply") from None
    except Exception as e:  # malformed opcodes raise anything from EOFError to TypeError
        raise RLBenchImportError(f"not a readable pickle ({type(e).__name__}: {str(e)[:160]})") from None


def safe_load(path: str | Path, limits: PickleLimits = LIMITS) -> Any:
    """Unpickle the file at ``path`` with :class:`RestrictedUnpickler` (see :func:`safe_loads`)."""
    path = Path(path)
    size = path.stat().st_size
    if size > limits.max_file_bytes:
        raise _too_big(f"{path} of bytes", size, limits.max_file_bytes)
    return safe_loads(path.read_bytes(), limits)


# -- writing RLBench-format pickles (fixtures, exports) ---------------------------------------
class _RLBenchNamePickler(pickle._Pickler):  # type: ignore[name-defined,misc]  # pure Python: we name globals
    """Pickles our stand-ins under RLBench's class names, so files read like RLBench's own."""

    def save_global(self, obj: Any, name: str | None = None) -> None:
        target = getattr(obj, "_rlbench_name", None) if obj in STAND_INS.values() else None
        if target is None:
            super().save_global(obj, name)
            return
        module, qualname = target
        if self.proto >= 4:
            self.save(module)
            self.save(qualname)
            self.write(pickle.STACK_GLOBAL)
        else:
            self.write(pickle.GLOBAL + f"{module}\n{qualname}\n".encode("ascii"))
        self.memoize(obj)


def dumps_rlbench(obj: Any, protocol: int = 4) -> bytes:
    """Pickle ``obj`` (holding :class:`RLBenchDemo`/:class:`RLBenchObservation`) as RLBench would.

    The classes are written as ``rlbench.demo.Demo`` and ``rlbench.backend.observation.Observation``
    so the file loads with RLBench installed, or with :func:`safe_load` without it.
    """
    buf = io.BytesIO()
    _RLBenchNamePickler(buf, protocol=protocol).dump(obj)
    return buf.getvalue()
