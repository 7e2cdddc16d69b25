"""State.info_arrays (binary per-env arrays) and ControlReply."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_common.messages import (
    ControlReply,
    MessageError,
    State,
    decode_json,
    decode_state,
    encode_json,
    encode_state,
)

from .frames import join, split

DTYPES = ["<f8", "<f4", "<i8", "|b1"]


def state(b=3, **info):
    return State(run_id="r1", episode=2, step=5, observations=np.zeros((b, 4), np.float32),
                 rewards=np.arange(b, dtype=float), terminated=np.zeros(b, bool),
                 truncated=np.zeros(b, bool), info_arrays=info)


@settings(max_examples=60, deadline=None)
@given(b=st.integers(1, 5), shapes=st.lists(
    st.tuples(st.sampled_from(DTYPES), st.lists(st.integers(0, 3), max_size=2)),
    max_size=5), seed=st.integers(0, 2**31))
def test_binary_roundtrip_keeps_dtype_shape_and_bits(b, shapes, seed):
    rng = np.random.default_rng(seed)
    info = {}
    for i, (dt, rest) in enumerate(shapes):
        shape = (b, *rest)
        if dt == "|b1":
            arr = rng.integers(0, 2, size=shape).astype(bool)
        elif dt == "<i8":
            arr = rng.integers(-2**62, 2**62, size=shape)
        else:
            arr = rng.normal(size=shape).astype(dt)
        info[f"a{i}"] = arr
    s = state(b, **info)
    back = decode_state(encode_state(s))
    assert back == s
    for name, arr in info.items():
        assert back.info_arrays[name].dtype == arr.dtype
        assert back.info_arrays[name].tobytes() == arr.tobytes()


def test_json_roundtrip_gives_the_same_values():
    s = state(2, energy_j=np.array([1.5, 2.25]), satisfied=np.array([[True, False]] * 2),
              order=np.array([[1], [0]]))
    back = decode_json(encode_json(s), State)
    assert back == s
    assert json.loads(encode_json(s))["info_arrays"]["energy_j"] == [1.5, 2.25]


def test_empty_info_is_the_default_and_old_payloads_still_decode():
    s = state(2)
    assert s.info_arrays == {}
    assert decode_state(encode_state(s)) == s


@pytest.mark.parametrize("info,match", [
    ({"x": np.zeros(4)}, "rows"),
    ({"Bad-Name": np.zeros(3)}, "names"),
    ({"x": np.array([1.0, np.nan, 0.0])}, "NaN"),
    ({"x": np.zeros(3, np.uint8)}, "dtype"),
    ({"x": np.zeros((3, 1, 1, 1, 1))}, "dims"),
    ({"x": "abc"}, "array"),
    ({"x": np.zeros(3, complex)}, "dtype"),
])
def test_bad_info_arrays_are_refused(info, match):
    with pytest.raises(ValueError, match=match):
        state(3, **info)


def _tamper(payload: bytes, edit) -> bytes:
    """Rewrite the header of a binary payload (keeping the 8-byte alignment)."""
    header, data = split(payload)
    edit(header)
    return join(header, data)


@pytest.mark.parametrize("edit", [
    lambda h: h["arrays"][-1].__setitem__(1, "<u8"),  # dtype outside the allowed set
    lambda h: h["arrays"][-1].__setitem__(0, "info_arrays.Bad"),  # bad name
    lambda h: h["arrays"].append(list(h["arrays"][-1])),  # repeated entry
    lambda h: h["fields"].__setitem__("info_arrays", {}),  # smuggled as a scalar
])
def test_tampered_binary_info_is_a_message_error(edit):
    payload = encode_state(state(3, x=np.arange(3, dtype=np.int64)))
    with pytest.raises(MessageError):
        decode_state(_tamper(payload, edit))


@settings(max_examples=200, deadline=None)
@given(cut=st.integers(0, 400), flip=st.integers(0, 400), value=st.integers(0, 255))
def test_corrupted_payloads_only_raise_message_error(cut, flip, value):
    payload = bytearray(encode_state(state(3, x=np.arange(3.0), y=np.ones((3, 2), bool))))
    if flip < len(payload):
        payload[flip] = value
    data = bytes(payload[:max(len(payload) - cut, 0)])
    try:
        decode_state(data)
    except MessageError:
        pass


def test_control_reply_slots():
    r = ControlReply(node_id="s1", node_kind="sim", command="ping", ok=True, max_runs=2,
                     runs={"a": "running", "b": "completed", "c": "queued"})
    assert r.active_runs == ["a", "c"] and r.free_slots == 0
    r2 = decode_json(encode_json(r))
    assert isinstance(r2, ControlReply) and r2 == r
    with pytest.raises(ValueError):
        ControlReply(node_id="s1", node_kind="sim", command="ping", ok=True,
                     runs={"a": "exploded"})
