"""Small hostile pickles, written opcode by opcode (shared by the tests and benchmarks/).

Each is under 1 kB and, without the limits of dr_core.decompose.importers.rlbench_pickle, would ask for
gigabytes, hang, or change the allow-list for the rest of the process.
"""

from __future__ import annotations

import struct

STOP, MARK, TUPLE, REDUCE, BUILD, NONE = b".", b"(", b"t", b"R", b"b", b"N"
EMPTY_DICT, EMPTY_LIST, SETITEM, APPENDS, TUPLE2, NEWOBJ = b"}", b"]", b"s", b"e", b"\x86", b"\x81"
PROTO2 = b"\x80\x02"


def glob(module: str, name: str) -> bytes:
    return b"c" + module.encode() + b"\n" + name.encode() + b"\n"


def long(n: int) -> bytes:
    data = n.to_bytes((n.bit_length() + 8) // 8, "little", signed=True)
    return b"\x8a" + bytes([len(data)]) + data


def text(s: str) -> bytes:
    b = s.encode()
    return b"\x8c" + bytes([len(b)]) + b  # SHORT_BINUNICODE (protocol 4 opcode; C unpickler reads any)


def call(fn: bytes, *args: bytes) -> bytes:
    return fn + MARK + b"".join(args) + TUPLE + REDUCE


def tup(*items: bytes) -> bytes:
    return MARK + b"".join(items) + TUPLE


def setattr_state(attr: str, value: bytes) -> bytes:
    """BUILD state (None, {attr: value}): the unpickler runs setattr(obj, attr, value)."""
    return NONE + EMPTY_DICT + text(attr) + value + SETITEM + TUPLE2 + BUILD


def self_sharing_list(levels: int = 60) -> bytes:
    """l0 = []; l(k+1) = [lk, lk]: 2**levels paths through a few hundred bytes (plain repr and
    numpy both walk every path)."""
    out = PROTO2 + EMPTY_LIST + b"q\x00"
    for k in range(levels):
        out += EMPTY_LIST + MARK + b"h" + bytes([k]) + b"h" + bytes([k]) + APPENDS + b"q" + bytes([k + 1])
    return out + STOP


GIB3 = 3 * 1024**3

# name -> (pickle bytes, what it would do unchecked)
BOMBS: dict[str, tuple[bytes, str]] = {
    "bytearray_of_int": (PROTO2 + call(glob("builtins", "bytearray"), long(GIB3)) + STOP, "3 GiB of zeros"),
    "set_of_range": (
        PROTO2 + call(glob("builtins", "set"), call(glob("builtins", "range"), long(10**9))) + STOP,
        "a set of 10**9 ints (~60 GB)",
    ),
    "frozenset_of_range": (
        PROTO2 + call(glob("builtins", "frozenset"), call(glob("builtins", "range"), long(10**9))) + STOP,
        "a frozenset of 10**9 ints",
    ),
    "ordereddict_of_range": (
        PROTO2
        + call(glob("collections", "OrderedDict"), call(glob("builtins", "range"), long(10**10)))
        + STOP,
        "iterates 10**10 items",
    ),
    "large_memo_index": (PROTO2 + NONE + b"r" + struct.pack("<I", 0xFFFFFFF0) + STOP, "a 32 GB memo table"),
    "frombuffer_of_int": (
        PROTO2
        + call(glob("numpy._core.numeric", "_frombuffer"), long(GIB3), text("u1"), tup(long(GIB3)), text("C"))
        + STOP,
        "bytes(3 GiB) then an array of it",
    ),
    "reconstruct_huge_shape": (
        PROTO2
        + call(
            glob("numpy._core.multiarray", "_reconstruct"),
            glob("numpy", "ndarray"),
            tup(long(10**10)),
            text("f8"),
        )
        + STOP,
        "an 80 GB array",
    ),
    "newobj_ndarray": (
        PROTO2 + glob("numpy", "ndarray") + tup(tup(long(10**10))) + NEWOBJ + STOP,
        "ndarray.__new__ with an 80 GB shape",
    ),
    "dtype_subarray": (
        PROTO2 + call(glob("numpy", "dtype"), text("(1000000000,)f8")) + STOP,
        "a dtype of 8 GB per item",
    ),
    "numpy_scalar_of_range": (
        PROTO2 + call(glob("numpy", "uint8"), call(glob("builtins", "range"), long(10**9))) + STOP,
        "np.uint8(range(10**9)): a 1 GB array",
    ),
    "self_sharing_list": (self_sharing_list(60), "repr / numpy walk 2**60 paths"),
    "mutate_codecs_defaults": (
        PROTO2 + glob("_codecs", "encode") + setattr_state("__defaults__", tup(text("rot13"))) + STOP,
        "changes _codecs.encode's defaults for the process",
    ),
    "mutate_record_class": (
        PROTO2 + glob("rlbench.demo", "Demo") + setattr_state("observations", NONE) + STOP,
        "replaces a record class's attribute for the process",
    ),
    "mutate_shared_dtype": (
        PROTO2
        + call(glob("numpy", "dtype"), text("f8"), b"\x89", b"\x89")
        + tup(long(3), text(">"), NONE, NONE, NONE, long(-1), long(-1), long(0))
        + BUILD
        + STOP,
        "flips numpy's shared float64 to big-endian",
    ),
}

# Within every per-object cap, too big as a whole: only the import child's memory limit stops
# it (10 uninitialised 240 MB arrays). Never load these in the test process itself.
_ARRAY_240MB = call(
    glob("numpy._core.multiarray", "_reconstruct"),
    glob("numpy", "ndarray"),
    tup(long(30_000_000)),
    text("f8"),
)
CHILD_ONLY: dict[str, tuple[bytes, str]] = {
    "arrays_within_caps": (PROTO2 + MARK + _ARRAY_240MB * 10 + b"l" + STOP, "10 x 240 MB arrays: 2.4 GB"),
}


def cpu_bomb(calls: int = 20_000) -> bytes:
    """``set(range(10**6))`` built and dropped ``calls`` times: every call within the caps, the
    memory flat, and minutes of CPU in all (6 bytes a call); only the import's time limit stops it."""
    out = PROTO2 + glob("builtins", "set") + b"q\x01" + call(glob("builtins", "range"), long(10**6))
    out += b"q\x02" + b"0" + b"0"  # memoise set and range(10**6), clear the stack
    return out + b"h\x01h\x02\x85R0" * calls + NONE + STOP  # get, get, TUPLE1, REDUCE, POP


# Within every cap and the child's memory limit, but endless: only the time limit stops them.
CPU_BOMBS: dict[str, tuple[bytes, str]] = {
    "set_of_range_rebuilt": (cpu_bomb(), "20,000 sets of 10**6 ints, one after another: minutes of CPU"),
}
