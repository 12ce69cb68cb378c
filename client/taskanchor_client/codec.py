"""Arrays on the wire: msgpack (openpi's layout), JSON (nested lists) and the gRPC `Tensor`.

All three share one strict decoder, `array_from_bytes`: the dtype string must parse, its kind must
not be V (void / structured), O (object) or c (complex), the shape must be a list of non-negative
ints, and shape x itemsize must equal the number of bytes. Nothing is ever unpickled. Violations
raise `ValueError` with a message that names the problem.

msgpack layout (byte-compatible with `openpi_client.msgpack_numpy`):

    np.ndarray -> {b"__ndarray__": True, b"data": raw C-order bytes, b"dtype": dtype.str,
                   b"shape": shape}
    np.generic -> {b"__npgeneric__": True, b"data": value.item(), b"dtype": dtype.str}

np.float64 scalars subclass float and travel as plain msgpack floats (as in openpi).
openpi writes the marker keys as msgpack bin (Python bytes); decoders in other languages often
write them as str, so `unpackb` accepts either. Decoded arrays are read-only views of the message
(no copy), as in openpi; call `.copy()` to get a writable array.
"""

from __future__ import annotations

import functools
import json
import math
import re
import reprlib
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np

if TYPE_CHECKING:
    from taskanchor_client.proto import policy_pb2

REFUSED_KINDS = frozenset("VOc")
_KIND_NAMES = {"V": "void/structured", "O": "object", "c": "complex"}

# One array-protocol type string ("<f4", "|u1", "<U8", "<M8[ns]"); numpy parses anything else
# (comma lists, tuples) with Python's own parser, which fails in ways no caller should meet.
_DTYPE_STRING = re.compile(r"[<>|=]?[A-Za-z]+[0-9]*(\[[A-Za-z0-9]+\])?")
_NDARRAY = "__ndarray__"
_NPGENERIC = "__npgeneric__"


def _previewer() -> reprlib.Repr:
    shown = reprlib.Repr()  # Python 3.11's Repr takes no arguments
    shown.maxlevel, shown.maxstring, shown.maxother = 3, 60, 60
    shown.maxlist = shown.maxtuple = shown.maxdict = 6
    return shown


_PREVIEW = _previewer()


def preview(value: object) -> str:
    """A short repr for error messages, bounded in length and depth: a huge or deeply nested
    value from the wire makes neither a huge message nor a deep recursion."""
    return _PREVIEW.repr(value)


def check_dtype(dtype: np.dtype) -> np.dtype:
    """Return `dtype` if it may travel on the wire, else raise ValueError saying why not."""
    if dtype.kind in REFUSED_KINDS:
        raise ValueError(
            f"dtype {dtype.str!r} ({_KIND_NAMES[dtype.kind]}) is not allowed on the wire; "
            "send plain numeric, bool or string arrays"
        )
    if dtype.itemsize == 0:
        raise ValueError(f"dtype {dtype.str!r} has no item size; give a sized dtype such as '<U8'")
    return dtype


def parse_dtype(dtype: object) -> np.dtype:
    """Parse a numpy dtype string from the wire ("<f4", "|u1", ...) and check it is allowed."""
    if not isinstance(dtype, str):
        raise ValueError(f"dtype must be a numpy dtype string such as '<f4', got {preview(dtype)}")
    return _parse_dtype_string(dtype)


@functools.lru_cache(maxsize=64)  # a message holds a few arrays of the same few dtypes
def _parse_dtype_string(dtype: str) -> np.dtype:
    if not _DTYPE_STRING.fullmatch(dtype):
        raise ValueError(
            f"dtype {preview(dtype)} is not a numpy dtype string of one type such as '<f4': "
            "structured and sub-array dtypes are not allowed on the wire"
        )
    try:
        parsed = np.dtype(dtype)
    except TypeError as error:
        raise ValueError(f"dtype {preview(dtype)} is not a numpy dtype string: {error}") from None
    return check_dtype(parsed)


def parse_shape(shape: object) -> tuple[int, ...]:
    """Check a shape from the wire: a list (or tuple) of non-negative ints."""
    if not isinstance(shape, list | tuple):
        raise ValueError(f"shape must be a list of non-negative ints, got {preview(shape)}")
    for dim in shape:
        # bool is an int subclass; a shape of [True] is a bug on the sender's side.
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 0:
            raise ValueError(
                f"shape must be a list of non-negative ints, got {preview(list(shape))}"
            )
    return tuple(shape)


def array_from_bytes(dtype: object, shape: object, data: object) -> np.ndarray:
    """The array that (dtype string, shape, raw C-order bytes) describe, as a read-only view.

    Raises ValueError when the dtype is refused or unparsable, the shape is malformed, or
    prod(shape) x itemsize != len(data).
    """
    parsed_dtype = parse_dtype(dtype)
    parsed_shape = parse_shape(shape)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ValueError(f"array data must be raw bytes, got {type(data).__name__}")
    # math.prod on Python ints cannot overflow, unlike numpy's own size computation.
    expected = math.prod(parsed_shape) * parsed_dtype.itemsize
    if expected != len(data):
        raise ValueError(
            f"array of shape {preview(list(parsed_shape))} and dtype {parsed_dtype.str!r} needs "
            f"{expected} bytes, got {len(data)}"
        )
    try:
        return np.frombuffer(data, dtype=parsed_dtype).reshape(parsed_shape)
    except ValueError as error:  # e.g. more dimensions than numpy supports
        shown = preview(list(parsed_shape))
        raise ValueError(f"cannot build an array of shape {shown}: {error}") from None


# --- msgpack -----------------------------------------------------------------------------------


def _pack_numpy(obj: object) -> object:
    """msgpack `default` hook: numpy arrays and scalars to openpi's dicts."""
    if isinstance(obj, np.ndarray):
        check_dtype(obj.dtype)
        return {
            b"__ndarray__": True,
            b"data": obj.tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        check_dtype(obj.dtype)
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot encode {type(obj).__name__} as msgpack")


def _field(obj: Mapping[Any, Any], name: str) -> Any:
    """obj[name] under a bytes or a str key; a missing field is a ValueError."""
    for key in _SPELLINGS[name]:
        if key in obj:
            return obj[key]
    raise ValueError(f"numpy object in msgpack message lacks its {name!r} field")


# Each key as openpi writes it (bytes) and as other encoders do (str), encoded once: the hook
# runs for every map of every message.
_SPELLINGS = {
    name: (name.encode(), name) for name in (_NDARRAY, _NPGENERIC, "data", "dtype", "shape")
}


def _is_marked(obj: Mapping[Any, Any], marker: str) -> bool:
    as_bytes, as_str = _SPELLINGS[marker]
    return obj.get(as_bytes) is True or obj.get(as_str) is True


def _unpack_numpy(obj: dict[Any, Any]) -> object:
    """msgpack `object_hook`: openpi's dicts back to numpy arrays and scalars."""
    if _is_marked(obj, _NDARRAY):
        return array_from_bytes(_field(obj, "dtype"), _field(obj, "shape"), _field(obj, "data"))
    if _is_marked(obj, _NPGENERIC):
        dtype = parse_dtype(_field(obj, "dtype"))
        value = _field(obj, "data")
        if isinstance(value, dict | list):
            raise ValueError(
                f"numpy scalar of dtype {dtype.str!r} carries a container: {preview(value)}"
            )
        try:
            return dtype.type(value)
        except (TypeError, ValueError, OverflowError) as error:
            raise ValueError(f"{preview(value)} is not a {dtype.str!r} scalar: {error}") from None
    return obj


def packb(obj: object) -> bytes:
    """msgpack bytes of `obj`, numpy arrays and scalars in openpi's layout.

    Raises ValueError for refused dtypes (kinds V, O, c) and TypeError for other objects msgpack
    cannot encode.
    """
    return msgpack.packb(obj, default=_pack_numpy, use_bin_type=True)


def unpackb(data: bytes) -> Any:
    """Decode msgpack bytes, rebuilding numpy arrays and scalars; malformed input is a ValueError.

    Map keys must be str or bytes; arrays come back read-only (see the module docstring).
    """
    try:
        return msgpack.unpackb(data, object_hook=_unpack_numpy, raw=False)
    except msgpack.StackError:
        raise ValueError(
            "malformed msgpack message: nested deeper than the decoder's limit"
        ) from None
    except (ValueError, TypeError, RecursionError, msgpack.UnpackException) as error:
        # msgpack's own FormatError has an empty message; name its class instead.
        raise ValueError(
            f"malformed msgpack message: {str(error) or type(error).__name__}"
        ) from None


# --- JSON --------------------------------------------------------------------------------------


def to_jsonable(obj: object) -> Any:
    """`obj` with numpy arrays as nested lists and numpy scalars as Python numbers, recursively.

    Mappings become dicts (keys must be str), lists and tuples become lists.
    """
    if isinstance(obj, np.ndarray):
        check_dtype(obj.dtype)
        return obj.tolist()
    if isinstance(obj, np.generic):
        check_dtype(obj.dtype)
        return obj.item()
    if isinstance(obj, Mapping):
        return {_json_key(key): to_jsonable(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(value) for value in obj]
    return obj


def _json_key(key: object) -> str:
    if not isinstance(key, str):
        raise TypeError(f"JSON object keys must be str, got {key!r}")
    return key


def json_dumps(obj: object) -> bytes:
    """UTF-8 JSON of `obj` (arrays as nested lists). NaN and infinity are refused (ValueError):
    they are not JSON, and a NaN in an observation is a bug to catch before it is sent."""
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":")).encode()


def json_loads(data: bytes | str) -> Any:
    """Parse JSON text; malformed input, too deep a nesting included, is a ValueError."""
    try:
        return json.loads(data)
    except RecursionError:  # the parser recurses once per nesting level
        raise ValueError("JSON nested deeper than the decoder's limit") from None


def array_from_json(value: object, dtype: np.dtype | type, ndim: int | None = None) -> np.ndarray:
    """A nested list of numbers as an array of `dtype`, without silent conversions.

    Integer dtypes take only integers (a float with no fraction, 66.0, is one) within the dtype's
    range (images: 0..255 for uint8); float dtypes take integers and floats; bool takes only
    booleans. The list must be rectangular and,
    if `ndim` is given, have that many dimensions. Raises ValueError otherwise.
    """
    target = check_dtype(np.dtype(dtype))
    if not isinstance(value, list | int | float | bool):
        raise ValueError(f"expected a nested list of numbers, got {type(value).__name__}")
    try:
        source = np.asarray(value)
    except ValueError as error:  # ragged lists
        raise ValueError(f"nested list is not rectangular: {error}") from None
    if ndim is not None and source.ndim != ndim:
        raise ValueError(f"expected {ndim} nested list levels, got shape {list(source.shape)}")
    if source.size == 0:
        return np.zeros(source.shape, dtype=target)
    if source.dtype.kind == "O":
        source = _beyond_int64(source, target)
    allowed = {"b": "b", "u": "iu", "i": "iu", "f": "iuf"}.get(target.kind)
    if allowed is None:
        raise ValueError(f"arrays of dtype {target.str!r} have no JSON form here")
    kind = source.dtype.kind
    if kind != "b" and target.kind != "b" and _holds_bool(value):
        kind = "b"  # numpy turns [True, 1.5] into floats silently; a boolean is not a number
    if kind == "f" and target.kind in "iu" and _whole_numbers(source):
        kind = "i"  # JSON has one number type: 66.0 is the integer 66
    if kind not in allowed:
        raise ValueError(f"expected {target.name} values, got {_json_kind_name(kind)} values")
    if target.kind in "iu":
        info = np.iinfo(target)
        low, high = source.min(), source.max()
        if low < info.min or high > info.max:
            raise ValueError(
                f"{target.name} values must lie in {info.min}..{info.max}, got {low}..{high}"
            )
    return source.astype(target)


def _beyond_int64(source: np.ndarray, target: np.dtype) -> np.ndarray:
    """numpy keeps JSON integers beyond int64 as Python objects: for a float dtype they become
    floats (infinite beyond float64), to be range-checked; for an integer dtype they are out of
    range. Other objects stay, to be refused as non-numeric."""
    values = source.ravel().tolist()
    if not all(type(value) in (int, float) for value in values):
        return source
    if target.kind in "iu":
        info = np.iinfo(target)
        raise ValueError(f"{target.name} values must lie in {info.min}..{info.max}")
    floats = [_as_float(value) for value in values]
    return np.array(floats, dtype=np.float64).reshape(source.shape)


def _holds_bool(value: object) -> bool:
    pending = [value]
    while pending:
        item = pending.pop()
        if type(item) is bool:
            return True
        if isinstance(item, list):
            pending.extend(item)
    return False


def _whole_numbers(source: np.ndarray) -> bool:
    return bool(np.isfinite(source).all() and (source == np.trunc(source)).all())


def _as_float(value: float) -> float:
    try:
        return float(value)
    except OverflowError:  # an integer beyond float64
        return math.inf if value > 0 else -math.inf


def _json_kind_name(kind: str) -> str:
    return {"b": "boolean", "i": "integer", "u": "integer", "f": "float"}.get(kind, "non-numeric")


# --- gRPC Tensor -------------------------------------------------------------------------------


def array_from_tensor(tensor: policy_pb2.Tensor) -> np.ndarray:
    """The array a `taskanchor.v1.Tensor` message holds (same checks as `array_from_bytes`)."""
    return array_from_bytes(tensor.dtype, list(tensor.shape), tensor.data)


def array_to_tensor(array: np.ndarray) -> policy_pb2.Tensor:
    """A `taskanchor.v1.Tensor` message of `array` (C-order bytes). Needs protobuf installed."""
    from taskanchor_client.proto import policy_pb2  # protobuf is an optional dependency

    check_dtype(array.dtype)
    return policy_pb2.Tensor(dtype=array.dtype.str, shape=array.shape, data=array.tobytes())


__all__ = [
    "REFUSED_KINDS",
    "array_from_bytes",
    "array_from_json",
    "array_from_tensor",
    "array_to_tensor",
    "check_dtype",
    "json_dumps",
    "json_loads",
    "packb",
    "parse_dtype",
    "parse_shape",
    "preview",
    "to_jsonable",
    "unpackb",
]
