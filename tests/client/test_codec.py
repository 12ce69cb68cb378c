"""The three array codecs: msgpack (openpi layout), JSON nested lists, gRPC Tensor."""

import json

import msgpack
import numpy as np
import pytest

from taskanchor_client import codec
from taskanchor_client.proto import policy_pb2

ROUND_TRIP_ARRAYS = {
    "uint8 image": np.arange(2 * 4 * 3, dtype=np.uint8).reshape(2, 4, 3),
    "float32 chunk": np.linspace(-1, 1, 30 * 7, dtype=np.float32).reshape(30, 7),
    "float64": np.array([np.pi, -0.0, 1e300]),
    "int64": np.array([-(2**63), 0, 2**63 - 1], dtype=np.int64),
    "bool": np.array([True, False]),
    "0-d": np.array(3.5, dtype=np.float32),
    "empty": np.zeros((0, 7), dtype=np.float32),
    "big-endian": np.arange(5, dtype=">i4"),
    "non-contiguous": np.arange(24, dtype=np.float32).reshape(4, 6)[:, ::2],
}


def _openpi_dict(array: np.ndarray) -> dict:
    """The layout openpi_client.msgpack_numpy writes, built by hand."""
    return {
        b"__ndarray__": True,
        b"data": array.tobytes(),
        b"dtype": array.dtype.str,
        b"shape": array.shape,
    }


@pytest.mark.parametrize("array", ROUND_TRIP_ARRAYS.values(), ids=ROUND_TRIP_ARRAYS.keys())
def test_msgpack_round_trip(array):
    decoded = codec.unpackb(codec.packb({"x": array, "nested": [array]}))
    for out in (decoded["x"], decoded["nested"][0]):
        assert out.dtype == array.dtype
        assert out.shape == array.shape
        np.testing.assert_array_equal(out, array)


def test_msgpack_big_array_round_trip():
    images = np.random.default_rng(0).integers(0, 256, (3, 224, 224, 3), dtype=np.uint8)
    data = codec.packb({"images": images})
    assert len(data) < images.nbytes + 100  # raw bytes, no per-element overhead
    np.testing.assert_array_equal(codec.unpackb(data)["images"], images)


def test_decoded_arrays_are_read_only_views():
    out = codec.unpackb(codec.packb(np.zeros(4, np.float32)))
    assert not out.flags.writeable
    out.copy()[0] = 1.0  # a copy is writable


@pytest.mark.parametrize("scalar", [np.float32(1.5), np.int64(-7), np.uint8(255), np.bool_(True)])
def test_msgpack_numpy_scalars(scalar):
    raw = msgpack.unpackb(codec.packb(scalar))
    assert raw == {b"__npgeneric__": True, b"data": scalar.item(), b"dtype": scalar.dtype.str}
    out = codec.unpackb(codec.packb(scalar))
    assert type(out) is type(scalar) and out == scalar


def test_float64_scalars_travel_as_plain_floats():
    """np.float64 subclasses float, so msgpack packs it natively (openpi does the same)."""
    assert codec.packb(np.float64(2.25)) == msgpack.packb(2.25)


def test_decodes_openpi_bytes():
    actions = np.arange(30 * 7, dtype=np.float32).reshape(30, 7)
    message = msgpack.packb(
        {
            "actions": _openpi_dict(actions),
            "server_timing": {"infer_ms": 12.5},
            "scalar": {b"__npgeneric__": True, b"data": 3, b"dtype": "<i8"},
        }
    )
    decoded = codec.unpackb(message)
    np.testing.assert_array_equal(decoded["actions"], actions)
    assert decoded["actions"].dtype == np.float32
    assert decoded["server_timing"] == {"infer_ms": 12.5}
    assert decoded["scalar"] == 3 and isinstance(decoded["scalar"], np.int64)


def test_encodes_openpi_bytes():
    image = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
    data = codec.packb({"observation/image": image, "prompt": "pick"})
    assert data == msgpack.packb({"observation/image": _openpi_dict(image), "prompt": "pick"})
    raw = msgpack.unpackb(data)
    assert raw["observation/image"] == {
        b"__ndarray__": True,
        b"data": image.tobytes(),
        b"dtype": "|u1",
        b"shape": [2, 2, 3],
    }


def test_accepts_str_marker_keys():
    """Non-Python msgpack writers usually emit str keys; same layout otherwise."""
    message = msgpack.packb(
        {"__ndarray__": True, "data": b"\x01\x02", "dtype": "|u1", "shape": [2]}
    )
    np.testing.assert_array_equal(codec.unpackb(message), np.array([1, 2], np.uint8))


@pytest.mark.parametrize(
    ("array", "kind"),
    [
        (np.array([object()], dtype=object), "object"),
        (np.array([1 + 2j]), "complex"),
        (np.zeros(2, dtype="i4,f4"), "void/structured"),
        (np.zeros(2, dtype="V4"), "void/structured"),
    ],
)
def test_encode_refuses_dtype_kinds(array, kind):
    with pytest.raises(ValueError, match=f"{kind}.*is not allowed on the wire"):
        codec.packb({"x": array})
    with pytest.raises(ValueError, match=kind):
        codec.to_jsonable(array)
    with pytest.raises(ValueError, match=kind):
        codec.array_to_tensor(array)


def test_encode_refuses_complex_scalar():
    with pytest.raises(ValueError, match="complex"):
        codec.packb(np.complex64(1j))


@pytest.mark.parametrize("dtype", ["|O", "<c8", "|V4", "<i4,<f4"])
def test_decode_refuses_dtype_kinds(dtype):
    message = msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": dtype, b"shape": [0]})
    with pytest.raises(ValueError, match="not allowed on the wire"):
        codec.unpackb(message)
    scalar = msgpack.packb({b"__npgeneric__": True, b"data": 0, b"dtype": dtype})
    with pytest.raises(ValueError, match="not allowed on the wire"):
        codec.unpackb(scalar)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({b"dtype": "<f4", b"shape": [2, 3], b"data": b"\x00" * 20}, "needs 24 bytes, got 20"),
        ({b"dtype": "<f4", b"shape": [2], b"data": b"\x00" * 9}, "needs 8 bytes, got 9"),
        ({b"dtype": "<f4", b"shape": [-1], b"data": b""}, "non-negative ints"),
        ({b"dtype": "<f4", b"shape": [1.0], b"data": b"\x00" * 4}, "non-negative ints"),
        ({b"dtype": "<f4", b"shape": [True], b"data": b"\x00" * 4}, "non-negative ints"),
        ({b"dtype": "<f4", b"shape": 4, b"data": b"\x00" * 16}, "non-negative ints"),
        ({b"dtype": "float4", b"shape": [1], b"data": b"\x00"}, "not a numpy dtype string"),
        ({b"dtype": 5, b"shape": [1], b"data": b"\x00"}, "dtype must be a numpy dtype string"),
        ({b"dtype": "<f4", b"shape": [1], b"data": "abcd"}, "raw bytes"),
        ({b"dtype": "<f4", b"shape": [1]}, "lacks its 'data' field"),
        ({b"dtype": "|S0", b"shape": [10**9], b"data": b""}, "no item size"),
        ({b"dtype": "|u1", b"shape": [2**40, 2**40], b"data": b""}, "needs"),
    ],
)
def test_decode_refuses_malformed_arrays(fields, message):
    data = msgpack.packb({b"__ndarray__": True, **fields})
    with pytest.raises(ValueError, match=message):
        codec.unpackb(data)


def test_decode_refuses_malformed_msgpack():
    with pytest.raises(ValueError, match="malformed msgpack"):
        codec.unpackb(b"\xc1")
    with pytest.raises(ValueError, match="malformed msgpack"):
        codec.unpackb(msgpack.packb([1]) + b"\x01")  # trailing bytes


def test_packb_refuses_unknown_objects():
    with pytest.raises(TypeError, match="cannot encode"):
        codec.packb({"x": {1, 2}})


def test_never_unpickles():
    """A pickle payload in the data field is just bytes of the declared dtype."""
    import pickle

    payload = pickle.dumps(object())
    data = msgpack.packb(
        {b"__ndarray__": True, b"data": payload, b"dtype": "|u1", b"shape": [len(payload)]}
    )
    out = codec.unpackb(data)
    assert out.dtype == np.uint8 and out.tobytes() == payload


# --- JSON ----------------------------------------------------------------------------------------


def test_json_round_trip():
    image = np.arange(2 * 2 * 3, dtype=np.uint8).reshape(2, 2, 3)
    state = np.array([0.1, -2.5, 3.0], np.float32)
    text = codec.json_dumps({"images": {"main": image}, "state": state, "n": np.int64(3)})
    body = json.loads(text)
    assert body["images"]["main"][1][1] == [9, 10, 11]
    assert body["n"] == 3
    np.testing.assert_array_equal(codec.array_from_json(body["images"]["main"], np.uint8), image)
    out = codec.array_from_json(body["state"], np.float32, ndim=1)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, state)  # float32 -> JSON float -> float32 is exact


def test_json_refuses_nan():
    with pytest.raises(ValueError, match="Out of range float"):
        codec.json_dumps({"state": np.array([np.nan], np.float32)})


@pytest.mark.parametrize(
    ("value", "dtype", "ndim", "message"),
    [
        ([[1, 2], [3]], np.uint8, None, "not rectangular"),
        ([256], np.uint8, None, r"must lie in 0\.\.255, got 256\.\.256"),
        ([-1, 3], np.uint8, None, r"must lie in 0\.\.255"),
        ([1.5], np.uint8, None, "expected uint8 values, got float values"),
        ([True], np.float32, None, "expected float32 values, got boolean values"),
        ([1.5, True], np.float32, None, "expected float32 values, got boolean values"),
        ([[3, False]], np.uint8, None, "expected uint8 values, got boolean values"),
        (["a"], np.float32, None, "non-numeric"),
        ([2**70], np.int64, None, "must lie in"),
        ([2**70, "a"], np.float32, None, "non-numeric"),
        ([1, 2], np.float32, 2, "expected 2 nested list levels, got shape"),
        ("1,2", np.float32, None, "expected a nested list"),
        ([[1 + 0j]], np.complex64, None, "complex"),
    ],
)
def test_array_from_json_refuses(value, dtype, ndim, message):
    with pytest.raises(ValueError, match=message):
        codec.array_from_json(value, dtype, ndim=ndim)


def test_array_from_json_accepts_ints_as_floats_and_empty_lists():
    assert codec.array_from_json([1, 2], np.float32).dtype == np.float32
    empty = codec.array_from_json([], np.float32, ndim=1)
    assert empty.shape == (0,) and empty.dtype == np.float32
    assert codec.array_from_json([66.0, 2], np.uint8).tolist() == [66, 2]  # JSON: 66.0 is 66
    # JSON integers have no size limit: beyond int64 they are still numbers.
    big = codec.array_from_json([10**30, 1.5], np.float32)
    np.testing.assert_array_equal(big, np.array([1e30, 1.5], np.float32))


def test_json_decoding_errors_name_the_problem():
    with pytest.raises(ValueError, match="nested deeper"):
        codec.json_loads("[" * 5000 + "]" * 5000)
    with pytest.raises(ValueError, match="nested deeper"):
        codec.unpackb(b"\x91" * 100_000 + b"\x00")
    for dtype in ("01,i4", "(2,)i4", "[('a', 'i4')]", "i4, f8"):  # numpy would parse these as code
        with pytest.raises(ValueError, match="numpy dtype string"):
            codec.parse_dtype(dtype)
    with pytest.raises(ValueError, match="shape must be a list") as refused:
        codec.array_from_bytes("|u1", "s" * 100_000, b"")
    assert len(str(refused.value)) < 200  # a preview of the value, not all of it


# --- gRPC Tensor ---------------------------------------------------------------------------------


@pytest.mark.parametrize("array", ROUND_TRIP_ARRAYS.values(), ids=ROUND_TRIP_ARRAYS.keys())
def test_tensor_round_trip(array):
    tensor = codec.array_to_tensor(array)
    assert tensor.dtype == array.dtype.str and list(tensor.shape) == list(array.shape)
    parsed = policy_pb2.Tensor.FromString(tensor.SerializeToString())
    out = codec.array_from_tensor(parsed)
    assert out.dtype == array.dtype
    np.testing.assert_array_equal(out, array)


@pytest.mark.parametrize(
    ("tensor", "message"),
    [
        (policy_pb2.Tensor(dtype="<f4", shape=[3], data=b"\x00" * 8), "needs 12 bytes, got 8"),
        (policy_pb2.Tensor(dtype="|O", shape=[1], data=b"\x00" * 8), "object"),
        (policy_pb2.Tensor(dtype="<c16", shape=[1], data=b"\x00" * 16), "complex"),
        (policy_pb2.Tensor(dtype="", shape=[1], data=b"\x00"), "not a numpy dtype string"),
        (policy_pb2.Tensor(dtype="<f4", shape=[-2], data=b""), "non-negative ints"),
    ],
)
def test_tensor_refuses(tensor, message):
    with pytest.raises(ValueError, match=message):
        codec.array_from_tensor(tensor)
