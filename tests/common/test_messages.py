"""Message models, binary and JSON codecs: round trips, strictness, garbage in -> MessageError."""

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from uavris_common.messages import (
    BINARY_MAGIC,
    Action,
    Control,
    EnvSpec,
    MessageError,
    State,
    Status,
    Telemetry,
    construct_action,
    construct_state,
    decode_action,
    decode_json,
    decode_state,
    encode_action,
    encode_json,
    encode_state,
)

from .frames import frame, join, split


def make_state(b=4, d=3, seed=0, **kw):
    rng = np.random.default_rng(seed)
    fields = dict(run_id="run1", episode=2, step=5,
                  observations=rng.normal(size=(b, d)).astype(np.float32),
                  rewards=rng.normal(size=b), terminated=rng.random(b) < 0.5,
                  truncated=np.zeros(b, bool), info={"mean_rate_bps": 1.5e6, "note": "x"})
    fields.update(kw)
    return State(**fields)


def make_action(b=4, n=3, seed=0):
    rng = np.random.default_rng(seed)
    return Action(run_id="run1", episode=2, step=5, actions=rng.integers(0, 4, size=(b, n)))


def make_spec(**kw):
    fields = dict(run_id="run1", scenario_name="paper-fig3", scenario_hash="ab12",
                  num_envs=4, observation_dim=3, observation_low=-1.0, observation_high=1.0,
                  action_nvec=[4, 4, 4], action_branch_names=["move", "ris", "power"],
                  noop_action=[0, 0, 0], episode_length=100, reward_variant="sum_rate",
                  seed=7)
    fields.update(kw)
    return EnvSpec(**fields)


def make_telemetry(b=2, k=3):
    return Telemetry(run_id="run1", episode=0, step=1, uav_position_m=np.ones((b, 3)),
                     user_positions_m=np.zeros((b, k, 2)), rates_bps=np.full((b, k), 2e6),
                     rate_min_bps=1e6, satisfied=np.ones((b, k), bool),
                     propulsion_power_w=np.full(b, 150.0), energy_j=np.full(b, 10.0),
                     tx_power_w=np.full(b, 0.5), reward=np.linspace(0, 1, b),
                     los={"uav_user": np.ones((b, k), bool), "uav_ris": [True] * b})


# --- binary round trips (invariant: decode(encode(x)) == x, bit for bit) ---------------

@settings(max_examples=40, deadline=None)
@given(obs=hnp.arrays(np.float32, hnp.array_shapes(min_dims=2, max_dims=2, max_side=17),
                      elements=st.floats(-1e6, 1e6, width=32)),
       episode=st.integers(0, 2**40), step=st.integers(0, 2**31))
def test_state_binary_roundtrip(obs, episode, step):
    b = obs.shape[0]
    s = State(run_id="r", episode=episode, step=step, observations=obs,
              rewards=np.arange(b, dtype=np.float64) - 0.5, terminated=np.arange(b) % 2 == 0,
              truncated=np.arange(b) % 3 == 0)
    back = decode_state(encode_state(s))
    assert back == s
    assert back.observations.dtype == np.float32 and back.observations.flags.writeable
    np.testing.assert_array_equal(back.observations.view(np.uint32), obs.view(np.uint32))


@settings(max_examples=40, deadline=None)
@given(acts=hnp.arrays(np.int64, hnp.array_shapes(min_dims=2, max_dims=2, max_side=9),
                       elements=st.integers(0, 2**62)))
def test_action_binary_roundtrip(acts):
    a = Action(run_id="r", episode=0, step=0, actions=acts)
    assert decode_action(encode_action(a)) == a


def test_binary_layout_is_aligned_and_little_endian():
    p = encode_state(make_state(b=3, d=5))
    assert p[:4] == BINARY_MAGIC
    flen, llen = struct.unpack_from("<II", p, 4)
    assert p[12:12 + flen].startswith(b"{") and p[12 + flen:12 + flen + llen].startswith(b"[")
    header, data = split(p)
    assert len(p) - len(data) == 12 + flen + llen + (-(12 + flen + llen) % 8)
    assert p[12 + flen + llen:len(p) - len(data)] == bytes(len(p) - len(data) - 12 - flen - llen)
    assert [a[:2] for a in header["arrays"]] == [["observations", "<f4"], ["rewards", "<f8"],
                                                 ["terminated", "|b1"], ["truncated", "|b1"]]
    assert header["fields"]["kind"] == "state" and header["fields"]["schema_version"] == 1
    assert len(p) % 8 == 0


def test_state_json_roundtrip_and_discriminator():
    s = make_state()
    assert decode_json(encode_json(s), State) == s
    assert decode_json(encode_json(s)) == s  # chosen by "kind"
    for msg in (make_spec(), make_telemetry(), make_action(),
                Status(run_id="run1", node_id="sim-1", node_kind="sim", state="running",
                       episode=1, episodes_total=10, step=3, metrics={"return": -1.5},
                       counters={"malformed_actions": 0}, wall_time_s=0.25),
                Control(command="start_run", run_id="run1",
                        payload={"scenario": {"users": 4}, "episodes": 3, "seed": 1}),
                Control(command="ping")):
        assert decode_json(encode_json(msg)) == msg
        assert decode_json(encode_json(msg), type(msg)) == msg


# --- garbage in -> MessageError, never anything else ------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_raise_message_error(data):
    for decode in (decode_state, decode_action, decode_json):
        with pytest.raises(MessageError):
            decode(data)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_corrupted_valid_payloads_raise_message_error_or_decode(data):
    good = bytearray(encode_state(make_state(b=3, d=2)))
    n = data.draw(st.integers(1, 8))
    for _ in range(n):
        i = data.draw(st.integers(0, len(good) - 1))
        good[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(good)))
    try:
        decoded = decode_state(bytes(good[:cut]) if data.draw(st.booleans()) else bytes(good))
    except MessageError:
        return
    assert isinstance(decoded, State)  # a flip inside float data can still be valid


def _payload(header, arrays=b""):
    return join(header, arrays)


@pytest.mark.parametrize("header,arrays,match", [
    ({"fields": [], "arrays": []}, b"", "fields must be a JSON object"),
    ({"fields": {}, "arrays": {}}, b"", "layout must be a JSON list"),
    ({"fields": {}, "arrays": []}, b"", "arrays"),
    ({"fields": {}, "arrays": [["observations", "<f8", [1, 1]]]}, b"\0" * 8, "dtype"),
    ({"fields": {}, "arrays": [["observations", "<f4", [2**40, 2**40]]]}, b"", "needs"),
    ({"fields": {}, "arrays": [["observations", "<f4", [-1, 1]]]}, b"", "shape"),
    ({"fields": {}, "arrays": [["observations", "<f4", [True, 1]]]}, b"", "shape"),
    ({"fields": {}, "arrays": [["observations", "<f4", "1x1"]]}, b"", "shape"),
    ({"fields": {}, "arrays": [["evil", "<f4", [1]]]}, b"", "array entry"),
    ({"fields": {"observations": 1}, "arrays": []}, b"", "scalars"),
])
def test_crafted_headers(header, arrays, match):
    with pytest.raises(MessageError, match=match):
        decode_state(_payload(header, arrays))


def _state_payload_with(fields_patch=None, bool_byte=0):
    header, body = split(encode_state(make_state(b=1, d=1)))
    header["fields"].update(fields_patch or {})
    if bool_byte:
        body = body[:16] + bytes([bool_byte]) + body[17:]  # first byte of "terminated"
    return _payload(header, body)


@pytest.mark.parametrize("patch,match", [
    ({"schema_version": 2}, "schema_version"),
    ({"kind": "action"}, "kind"),
    ({"run_id": "../../etc"}, "run_id"),
    ({"episode": -1}, "episode"),
    ({"episode": "1"}, "episode"),
    ({"step": True}, "step"),
    ({"step": 1.0}, "step"),
    ({"extra": 1}, "extra"),
])
def test_wrong_schema_fields(patch, match):
    with pytest.raises(MessageError, match=match):
        decode_state(_state_payload_with(patch))


def test_non_boolean_bytes_in_bool_array():
    assert decode_state(_state_payload_with()).terminated.dtype == bool
    with pytest.raises(MessageError, match="non-boolean"):
        decode_state(_state_payload_with(bool_byte=2))


def test_nan_observation_rejected_both_ways():
    s = make_state(b=2, d=2)
    obs = s.observations.copy()
    obs[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        make_state(b=2, d=2, observations=obs)
    good = encode_state(s)
    i = good.index(s.observations.tobytes())
    bad = good[:i] + np.float32(np.nan).tobytes() + good[i + 4:]
    with pytest.raises(MessageError, match="NaN"):
        decode_state(bad)


def test_state_action_cross_decoding_rejected():
    with pytest.raises(MessageError):
        decode_action(encode_state(make_state()))
    with pytest.raises(MessageError):
        decode_state(encode_action(make_action()))
    with pytest.raises(MessageError, match="kind"):
        decode_json(encode_json(make_action()), State)


@pytest.mark.parametrize("payload", [b"{", b"[]", b"null", b'{"kind": "nope"}', b"\xff\xfe",
                                     b'{"kind": "status"}', "not json", 12, None])
def test_json_garbage(payload):
    with pytest.raises(MessageError):
        decode_json(payload)
    with pytest.raises(MessageError):
        decode_json(payload, Status)


# --- model validation -----------------------------------------------------------------

def test_state_shape_consistency():
    with pytest.raises(ValueError, match="rewards"):
        make_state(b=3, rewards=np.zeros(2))
    with pytest.raises(ValueError, match="2-D"):
        make_state(observations=np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="dtype"):
        make_state(b=2, terminated=np.array([0, 1]))  # ints are not bools
    with pytest.raises(ValueError, match="dtype"):
        Action(run_id="r", episode=0, step=0, actions=np.zeros((1, 2)))  # floats are not ints
    with pytest.raises(ValueError):
        make_state(b=0, d=3)


def test_equality_compares_arrays():
    s = make_state()
    t = make_state(observations=s.observations + 1)
    assert s == make_state() and s != t


def test_env_spec_validation():
    make_spec()
    with pytest.raises(ValueError, match="observation_low"):
        make_spec(observation_low=1.0, observation_high=1.0)
    with pytest.raises(ValueError, match="noop_action"):
        make_spec(noop_action=[0, 4, 0])
    with pytest.raises(ValueError, match="entries"):
        make_spec(action_branch_names=["a", "b"])
    with pytest.raises(ValueError, match="distinct"):
        make_spec(action_branch_names=["a", "a", "b"])
    with pytest.raises(ValueError):
        make_spec(observation_high=float("inf"))
    assert make_spec(action_nvec=(4, 4, 4)).action_nvec == [4, 4, 4]  # tuples accepted


def test_check_against_spec():
    spec = make_spec()
    make_state().check_against(spec)
    make_action().check_against(spec)
    with pytest.raises(MessageError, match="shape"):
        make_state(b=5).check_against(spec)
    bad = make_action()
    bad.actions[1, 2] = 4
    with pytest.raises(MessageError, match=r"actions\[1, 2\]=4.*'power'"):
        bad.check_against(spec)
    bad.actions[1, 2] = -1
    with pytest.raises(MessageError):
        bad.check_against(spec)
    with pytest.raises(MessageError, match="run_id"):
        make_state().check_against(make_spec(run_id="other"))


def test_telemetry_shapes():
    make_telemetry()
    with pytest.raises(ValueError, match="rates_bps"):
        Telemetry(**{**make_telemetry().model_dump(), "rates_bps": [[1.0], [1.0]]})
    with pytest.raises(ValueError, match="los"):
        Telemetry(**{**make_telemetry().model_dump(), "los": {"uav_ris": [True]}})
    with pytest.raises(ValueError):
        Telemetry(**{**make_telemetry().model_dump(), "energy_j": [float("nan"), 1.0]})


def test_control_and_status_validation():
    with pytest.raises(ValueError, match="run_id is required"):
        Control(command="start_run")
    with pytest.raises(ValueError):
        Control(command="format_disk", run_id="r")
    with pytest.raises(ValueError):
        Status(run_id="r", node_id="n", node_kind="sim", state="exploded")
    with pytest.raises(ValueError):
        Status(run_id="r", node_id="n", node_kind="sim", state="idle", counters={"x": -1})


# --- hand-written header checks (the binary hot path skips pydantic) -------------------

@pytest.mark.parametrize("patch,match", [
    ({"info": [1, 2]}, "info"),
    ({"info": "x"}, "info"),
    ({"run_id": 7}, "run_id"),
    ({"run_id": "a" * 65}, "run_id"),
    ({"run_id": "ok\n"}, "run_id"),
    ({"schema_version": "1"}, "schema_version"),
    ({"schema_version": True}, "schema_version"),
    ({"episode": 2.5}, "episode"),
    ({"step": None}, "step"),
])
def test_header_field_checks_name_the_field(patch, match):
    with pytest.raises(MessageError, match=match):
        decode_state(_state_payload_with(patch))


def test_header_without_a_run_id_is_refused():
    p = bytearray(encode_state(make_state(b=1, d=1)))
    header, data = split(p)
    del header["fields"]["run_id"]
    with pytest.raises(MessageError, match="run_id"):
        decode_state(_payload(header, data))


@pytest.mark.parametrize("token", [b"NaN", b"Infinity", b"-Infinity"])
def test_non_finite_constants_in_a_header_are_refused(token):
    good = encode_state(make_state(b=1, d=1, info={"x": 1.5}))
    bad = good.replace(b'"x":1.5', b'"x":' + token.ljust(3))
    with pytest.raises(MessageError, match="finite|header"):
        decode_state(bad)


def test_deeply_nested_header_is_a_message_error():
    nested = b"[" * 100_000 + b"]" * 100_000
    with pytest.raises(MessageError):
        decode_state(frame(b'{"info":{"a":' + nested + b"}}", b"[]"))
    with pytest.raises(MessageError):
        decode_state(frame(b"{}", nested))
    with pytest.raises(MessageError):
        decode_state(_payload({"fields": {}, "arrays": []}))


def test_v1_payloads_are_refused_with_a_clear_error():
    v1 = b"UVRB" + struct.pack("<I", 2) + b"{}" + b"\0" * 6
    with pytest.raises(MessageError, match="framing v1"):
        decode_state(v1)


def test_segment_lengths_that_do_not_fit_are_refused():
    good = encode_state(make_state(b=1, d=1))
    for flen, llen in ((2**31, 0), (0, 2**31), (len(good), 0), (0, len(good))):
        with pytest.raises(MessageError, match="header lengths"):
            decode_state(good[:4] + struct.pack("<II", flen, llen) + good[12:])


def test_fast_decode_equals_validated_model():
    """The hand-checked decode builds exactly what pydantic validation would."""
    s = make_state(b=3, d=2, info_arrays={"energy_j": np.arange(3.0),
                                          "satisfied": np.ones((3, 2), bool)})
    back = decode_state(encode_state(s))
    again = State.model_validate({k: getattr(back, k) for k in State.model_fields})
    assert back == again == s
    # the same model: field order (what model_dump writes), fields set, JSON
    assert list(back.__dict__) == list(again.__dict__) == list(State.model_fields)
    assert back.model_fields_set == s.model_fields_set - {"schema_version", "kind"} | {"info"}
    assert back.model_dump_json() == s.model_dump_json()
    a = make_action()
    back_a = decode_action(encode_action(a))
    assert back_a == Action.model_validate({k: getattr(back_a, k) for k in Action.model_fields})
    assert back_a.actions.flags.writeable


# --- the cached array layout: every message is still checked --------------------------


def _info_state(b=3, **kw):
    info = {"rates_bps": np.full((b, 2), 1e6), "satisfied": np.ones((b, 2), bool),
            "decoding_order": np.zeros((b, 1), np.int64)}
    return make_state(b=b, d=2, info_arrays=info, **kw)


def _poke(payload: bytes, array_bytes: bytes, new: bytes) -> bytes:
    """Replace the first occurrence of an array's bytes in the data region."""
    i = payload.rindex(array_bytes)
    return payload[:i] + new + payload[i + len(new):]


def test_cached_layout_still_refuses_non_finite_values():
    good = _info_state()
    decode_state(encode_state(good))  # the layout is now known
    rates = good.info_arrays["rates_bps"].copy()
    bad = rates.copy()
    bad[2, 1] = np.inf
    payload = _poke(encode_state(good), rates.tobytes(), bad.tobytes())
    with pytest.raises(MessageError, match=r"info_arrays\['rates_bps'\] contains NaN or inf"):
        decode_state(payload)
    obs = good.observations.copy()
    obs[0, 0] = np.nan
    payload = _poke(encode_state(good), good.observations.tobytes(), obs.tobytes())
    with pytest.raises(MessageError, match="observations: array contains NaN"):
        decode_state(payload)


def test_cached_layout_still_refuses_non_boolean_bytes():
    good = _info_state()
    decode_state(encode_state(good))
    sat = good.info_arrays["satisfied"]
    payload = _poke(encode_state(good), sat.tobytes(), b"\x07" + sat.tobytes()[1:])
    with pytest.raises(MessageError, match="satisfied holds non-boolean bytes"):
        decode_state(payload)


def test_layout_with_bad_shapes_is_refused_every_time():
    # rows of an info array that do not match the batch: refused the first time and
    # again once that layout is cached
    s = _info_state()
    object.__setattr__(s, "info_arrays", {**s.info_arrays, "rates_bps": np.ones((2, 2))})
    payload = encode_state(s)
    for _ in range(2):
        with pytest.raises(MessageError, match=r"info_arrays\['rates_bps'\] must have 3 rows"):
            decode_state(payload)


def test_decoded_arrays_are_writable_copies_of_their_own():
    payload = bytearray(encode_state(_info_state()))
    a = decode_state(payload)
    b = decode_state(payload)
    for x in (a.observations, a.rewards, a.info_arrays["rates_bps"]):
        assert x.flags.writeable and not np.shares_memory(x, np.frombuffer(payload, np.uint8))
        assert not np.shares_memory(x, b.observations)
    a.observations[:] = 0.5
    a.info_arrays["rates_bps"][:] = 7.0
    np.testing.assert_array_equal(b.observations, _info_state().observations)
    payload[:] = bytes(len(payload))  # the transport buffer is reused
    assert (a.info_arrays["rates_bps"] == 7.0).all()


def test_cached_layout_does_not_admit_look_alike_dimensions():
    # [1, 2] is cached; [True, 2] and [1.0, 2] compare equal to it in Python but are not
    # integer dimensions: still refused
    good = make_state(b=1, d=2)
    decode_state(encode_state(good))
    header, data = split(encode_state(good))
    for fake in (True, 1.0):
        header["arrays"][0][2] = [fake, 2]
        with pytest.raises(MessageError, match="shape"):
            decode_state(join(header, data))


def test_trusted_constructors_match_model_construct():
    s = make_state(b=2, d=3, info_arrays={"energy_j": np.arange(2.0)})
    values = {k: getattr(s, k) for k in ("run_id", "episode", "step", "observations",
                                         "rewards", "terminated", "truncated", "info_arrays")}
    fast, slow = construct_state(**values), State.model_construct(**values)
    assert fast == slow == State.model_validate({**values, "info": None})
    assert list(fast.__dict__) == list(slow.__dict__)
    assert fast.model_fields_set == slow.model_fields_set
    assert fast.info is None and encode_state(fast) == encode_state(slow)
    a = make_action()
    av = {k: getattr(a, k) for k in ("run_id", "episode", "step", "actions")}
    assert construct_action(**av) == Action.model_construct(**av) == a
    assert construct_state(**{k: v for k, v in values.items() if k != "info_arrays"}) \
        .info_arrays == {}  # the default factory, a fresh dict each time
    with pytest.raises(TypeError, match="observations is required"):
        construct_state(run_id="r", episode=0, step=0)
