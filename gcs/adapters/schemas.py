"""Wire schemas of every Zenoh payload, in one module (ARCHITECTURE.md "Wire contracts").

Each payload is a versioned msgspec struct, encoded as JSON with the encoding string
``application/json;tandem.<Type>.v1``. Decoding is strict: unknown fields, missing
fields, wrong types, non-finite or absurd numbers and out-of-range stamps are rejected
(bounds below). A receiver drops and counts such a
payload and keeps running (see :class:`gcs.adapters.bus.Subscription`).

Times are ``time.monotonic_ns()`` of the sending host (one clock for every process on
a host); positions are ENU metres and quaternions ``(w, x, y, z)``.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import msgspec

# Every number on the wire is bounded, so a decoded message is always usable arithmetic:
# JSON has no NaN or inf (msgspec writes them as null, which fails the float check, and
# rejects a literal beyond the double range), and these bounds reject the absurd rest.
# Stamps and counters are non-negative int64 (time.monotonic_ns() fits for 292 years).
Real = Annotated[float, msgspec.Meta(ge=-1.0e9, le=1.0e9)]
"""A finite physical quantity (m, m/s, rad, ...): far beyond any vehicle's."""
Vec3 = tuple[Real, Real, Real]
Quat = tuple[Real, Real, Real, Real]
NonNegInt = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Label = Annotated[str, msgspec.Meta(max_length=64)]
"""A body, vehicle or mode name: short, so a flood of huge strings costs nothing."""


class _Msg(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    VERSION: ClassVar[int] = 1

    @classmethod
    def encoding(cls) -> str:
        return f"application/json;tandem.{cls.__name__}.v{cls.VERSION}"


class MocapPose(_Msg):
    """One rigid body in one mocap frame: ``tandem/<dep>/mocap/<body>/pose``."""

    t_ns: NonNegInt
    """Mid-exposure time of the frame (monotonic ns)."""
    seq: NonNegInt
    """Frame number of the mocap system."""
    body: Label
    position_m: Vec3
    quaternion_wxyz: Quat
    tracking_valid: bool
    frame_bodies: Annotated[int, msgspec.Meta(ge=0, le=1024)] = 0
    """How many poses the mocap publishes for this frame, this one included (a NatNet
    frame lists its bodies; an occluded one is left out). 0: not said. With it, the
    GCS cycles the moment a frame's last published body is in instead of waiting for
    an occluded one. Optional and additive: a v1 pose without it decodes as before."""


class DriveCmd(_Msg):
    """Speed and steering for the UGV: ``tandem/<dep>/<ugv>/cmd/drive``."""

    t_ns: NonNegInt
    seq: NonNegInt
    speed_mps: Real
    """Commanded drive speed (the U_G of eq. 23)."""
    steer_rad: Real
    """Front-wheel angle (the delta of eq. 22), positive turning left."""
    valid_for_ms: Annotated[int, msgspec.Meta(ge=1, le=10_000)]
    """The UGV brakes to rest when its newest command is older than this."""


class UgvState(_Msg):
    """The UGV's own report: ``tandem/<dep>/<ugv>/state``."""

    t_ns: NonNegInt
    seq: NonNegInt
    speed_mps: Real
    """Measured (wheel encoder) speed."""
    steer_rad: Real
    mode: Label
    """'drive' (following commands), 'stopped' (no fresh command: deadman)."""
    faults: list[str] = []
    commands_rejected: NonNegInt = 0
    """Malformed or out-of-date commands the UGV dropped so far."""
    command_counts: dict[Label, NonNegInt] = {}
    """The UGV's command counters by reason (rejected_future, rejected_stale,
    rejected_order, rejected_nonfinite, clipped, malformed, ...)."""


class Truth(_Msg):
    """True state of a simulated vehicle: ``tandem/<dep>/sim/<vehicle>/truth``.

    Simulation only: the mocap simulator samples it, the recorder scores against it.
    """

    t_ns: NonNegInt
    seq: NonNegInt
    vehicle: Label
    position_m: Vec3
    quaternion_wxyz: Quat
    velocity_mps: Vec3
    rates_radps: Vec3
    """Body (FLU) angular rates."""


class GcsStatus(_Msg):
    """The station's state for anyone watching: ``tandem/<dep>/gcs/status``."""

    t_ns: NonNegInt
    seq: NonNegInt
    phase: Label
    links: dict[Label, Label]
    """Per vehicle: 'ok', 'stale' or 'lost'."""
    errors: list[str] = []
    cycle_p99_us: Annotated[float, msgspec.Meta(ge=0.0, le=1.0e9)] = 0.0


Hz = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e6)]
Text = Annotated[str, msgspec.Meta(max_length=1024)]


class MocapBridgeStatus(_Msg):
    """``tandem mocap-bridge``'s health, once a second: ``tandem/<dep>/mocap/bridge/status``
    (docs/mocap.md). Bodies are named by vehicle; rates count frames over the last second."""

    t_ns: NonNegInt
    seq: NonNegInt
    system: Label
    """The ``motioncapture.connect`` type (optitrack, vicon, mock, ...)."""
    hostname: Text
    state: Literal["connecting", "connected", "stalled", "error"]
    """connecting: waiting for the server; connected: frames arrive; stalled: connected,
    no frame for a second; error: the bridge is giving up (``error`` says why) and exits."""
    error: Text = ""
    frames: NonNegInt = 0
    """Frames received since the connection."""
    rate_hz: Hz = 0.0
    body_rate_hz: dict[Label, Hz] = {}
    """Per vehicle: frames in which its rigid body was tracked."""
    body_age_s: dict[Label, Annotated[float, msgspec.Meta(ge=0.0, le=1.0e9)]] = {}
    """Per vehicle seen at least once: now minus its newest pose's exposure time."""
    missing: list[Label] = []
    """Vehicles whose rigid body was not tracked in the last second."""
    warnings: list[Text] = []
    """Rate out of band, bodies missing: what the bridge is warning about now."""


SCHEMAS: tuple[type[_Msg], ...] = (MocapPose, DriveCmd, UgvState, Truth, GcsStatus, MocapBridgeStatus)
BY_ENCODING: dict[str, type[_Msg]] = {t.encoding(): t for t in SCHEMAS}

_ENCODER = msgspec.json.Encoder()
_DECODERS = {t: msgspec.json.Decoder(t) for t in SCHEMAS}


def encode(msg: _Msg) -> bytes:
    return _ENCODER.encode(msg)


def decode(payload: bytes | memoryview, schema: type[_Msg]):
    """Decode strictly: a valid ``schema`` instance (every number finite and bounded),
    or ``msgspec.DecodeError`` (``msgspec.ValidationError`` is one) - never another
    exception, whatever the bytes (tests/unit/test_schemas_props.py)."""
    return _DECODERS[schema].decode(payload)


class Keys:
    """Key expressions of one deployment: ``tandem/<deployment>/<name>/<channel>``."""

    def __init__(self, deployment: str) -> None:
        self.root = f"tandem/{deployment}"

    def mocap_pose(self, body: str) -> str:
        return f"{self.root}/mocap/{body}/pose"

    def mocap_bridge_status(self) -> str:
        return f"{self.root}/mocap/bridge/status"

    def drive(self, ugv: str) -> str:
        return f"{self.root}/{ugv}/cmd/drive"

    def ugv_state(self, ugv: str) -> str:
        return f"{self.root}/{ugv}/state"

    def truth(self, vehicle: str) -> str:
        return f"{self.root}/sim/{vehicle}/truth"

    def truth_all(self) -> str:
        return f"{self.root}/sim/*/truth"

    def gcs_status(self) -> str:
        return f"{self.root}/gcs/status"

    def alive(self, node: str) -> str:
        return f"{self.root}/alive/{node}"

    def alive_all(self) -> str:
        return f"{self.root}/alive/*"
