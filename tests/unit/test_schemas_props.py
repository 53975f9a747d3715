"""Property tests of every Zenoh decoder: whatever arrives, ``decode`` returns a valid
message (all numbers finite and bounded) or raises ``msgspec.DecodeError`` - never
anything else, so a receiver's one ``except`` keeps it running."""

import json
import math
import os

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.adapters import schemas
from gcs.adapters.schemas import SCHEMAS, DriveCmd, GcsStatus, MocapPose, Truth, UgvState

INT63 = 2**63
PROPS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

VALID = {
    MocapPose: dict(t_ns=1, seq=2, body="uav1", position_m=[0.0, 1.0, 2.0], quaternion_wxyz=[1.0, 0.0, 0.0, 0.0],
                    tracking_valid=True),
    DriveCmd: dict(t_ns=1, seq=2, speed_mps=0.3, steer_rad=-0.1, valid_for_ms=200),
    UgvState: dict(t_ns=1, seq=2, speed_mps=0.3, steer_rad=0.1, mode="drive", faults=[], commands_rejected=0,
                   command_counts={"clipped": 1}),
    Truth: dict(t_ns=1, seq=2, vehicle="ugv1", position_m=[0.0, 0.0, 0.0], quaternion_wxyz=[1.0, 0.0, 0.0, 0.0],
                velocity_mps=[0.0, 0.0, 0.0], rates_radps=[0.0, 0.0, 0.0]),
    GcsStatus: dict(t_ns=1, seq=2, phase="cooperative", links={"uav1": "ok"}, errors=[], cycle_p99_us=12.5),
    schemas.MocapBridgeStatus: dict(t_ns=1, seq=2, system="optitrack", hostname="10.0.0.2", state="connected", error="",
                                    frames=240, rate_hz=120.0, body_rate_hz={"uav1": 119.0}, body_age_s={"uav1": 0.004},
                                    missing=["ugv1"], warnings=["ugv1 not tracked"]),
}

schema_st = st.sampled_from(SCHEMAS)
numbers = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([INT63 - 1, INT63, -1, 0, 1e308, -1e308, 1e-320, 1e9, 1e9 + 1]),
)
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=80)),
    lambda kids: st.one_of(st.lists(kids, max_size=6), st.dictionaries(st.text(max_size=12), kids, max_size=6)),
    max_leaves=30,
)


def assert_sane(msg, schema):
    """A decoded message: the right type, every number finite and within its bounds."""
    assert type(msg) is schema

    def walk(v):
        if isinstance(v, bool):
            return
        if isinstance(v, int):
            assert 0 <= v < INT63
        elif isinstance(v, float):
            assert math.isfinite(v) and abs(v) <= 1e9
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(k)
                walk(x)
        else:
            assert isinstance(v, str)

    for name in msg.__struct_fields__:
        walk(getattr(msg, name))


def decode_or_documented_error(payload, schema):
    try:
        msg = schemas.decode(payload, schema)
    except msgspec.DecodeError:  # ValidationError is a DecodeError
        return None
    assert_sane(msg, schema)
    return msg


@PROPS
@given(schema=schema_st, payload=st.binary(max_size=2048))
def test_arbitrary_bytes(schema, payload):
    decode_or_documented_error(payload, schema)
    decode_or_documented_error(memoryview(payload), schema)


@PROPS
@given(schema=schema_st, value=json_values)
def test_arbitrary_json(schema, value):
    # json.dumps writes NaN / Infinity literals and ints of any size: all garbage to us.
    decode_or_documented_error(json.dumps(value).encode(), schema)


@PROPS
@given(schema=schema_st, data=st.data())
def test_one_field_replaced_by_anything(schema, data):
    base = dict(VALID[schema])
    key = data.draw(st.sampled_from(sorted(base) + ["unknown_field"]))
    base[key] = data.draw(json_values)
    decode_or_documented_error(json.dumps(base).encode(), schema)


@PROPS
@given(schema=schema_st, data=st.data())
def test_one_number_replaced_by_any_number(schema, data):
    # The near-valid payloads a fuzzer or a buggy sender makes: one stamp, seq or float wrong.
    base = json.loads(json.dumps(VALID[schema]))
    paths = []
    for k, v in base.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            paths.append((k, None))
        elif isinstance(v, list):
            paths += [(k, i) for i in range(len(v))]
    k, i = data.draw(st.sampled_from(paths))
    x = data.draw(numbers)
    if i is None:
        base[k] = x
    else:
        base[k][i] = x
    msg = decode_or_documented_error(json.dumps(base).encode(), schema)
    if isinstance(x, float) and not math.isfinite(x):
        assert msg is None
    if isinstance(x, int) and not isinstance(x, bool) and (x < 0 or x >= INT63) and k in ("t_ns", "seq"):
        assert msg is None


@pytest.mark.parametrize("schema", SCHEMAS)
def test_valid_round_trips(schema):
    msg = msgspec.convert(VALID[schema], schema)
    assert schemas.decode(schemas.encode(msg), schema) == msg


@pytest.mark.parametrize("schema", SCHEMAS)
def test_non_finite_values_encode_to_something_decode_rejects(schema):
    # A sender with a NaN in a float field: msgspec writes null, the receiver rejects it.
    base = dict(VALID[schema])
    for k, v in base.items():
        if isinstance(v, float):
            for bad in (math.nan, math.inf, -math.inf):
                payload = msgspec.json.encode({**base, k: bad})
                with pytest.raises(msgspec.ValidationError):
                    schemas.decode(payload, schema)


MIB = 1 << 20


@pytest.mark.parametrize("schema", SCHEMAS)
@pytest.mark.parametrize(
    "payload",
    [
        b"[" * MIB,  # nesting far past any recursion limit
        b"{" * MIB,
        os.urandom(MIB),
        b'"' + b"a" * (MIB - 2) + b'"',
        b"1" * MIB,  # one enormous integer literal
        b"0." + b"1" * MIB,
    ],
    ids=["brackets", "braces", "random", "string", "int", "float"],
)
def test_one_mib_payloads(schema, payload):
    assert decode_or_documented_error(payload, schema) is None


def test_one_mib_label_is_rejected():
    big = dict(VALID[MocapPose], body="x" * MIB)
    with pytest.raises(msgspec.ValidationError):
        schemas.decode(json.dumps(big).encode(), MocapPose)


def test_stamps_and_seqs_are_non_negative_int64():
    for t_ns, ok in [(0, True), (INT63 - 1, True), (INT63, False), (-1, False), (2**64, False), (1.0, False)]:
        payload = json.dumps(dict(VALID[DriveCmd], t_ns=t_ns)).encode()
        assert (decode_or_documented_error(payload, DriveCmd) is not None) == ok, t_ns


def test_frame_bodies_is_optional_and_bounded():
    """MocapPose.frame_bodies: a v1 pose without it decodes (0, not said); a count out
    of 0..1024 or not an integer is rejected like any bad field."""
    assert schemas.decode(json.dumps(VALID[MocapPose]).encode(), MocapPose).frame_bodies == 0
    assert schemas.decode(json.dumps(dict(VALID[MocapPose], frame_bodies=2)).encode(), MocapPose).frame_bodies == 2
    for bad in (-1, 1025, 1.5, "2", None):
        with pytest.raises(msgspec.ValidationError):
            schemas.decode(json.dumps(dict(VALID[MocapPose], frame_bodies=bad)).encode(), MocapPose)
