"""The GCS side of one MAVLink 2 link to an autopilot (PX4 or ArduPilot), over pymavlink.

One :class:`MavlinkLink` per vehicle. It is a context manager: entering opens the
transport and starts one reader thread; leaving stops and joins the thread and closes
the transport, also when the body raised.

The reader thread is the only consumer of incoming bytes. pymavlink's ``recv_match``
throws away messages of other types, so nothing else may read: the thread parses
everything, keeps the newest message of each type, updates the vehicle's status,
resolves commands from ``COMMAND_ACK`` and parameters from ``PARAM_VALUE``, and sends the
GCS heartbeat (1 Hz), command retries and timeouts from its own loop. Callers never
wait on the network: setpoints build and send one datagram; commands return a
:class:`CommandHandle` to poll.

Rules kept here:

- MAVLink 2 only (MAVLink 1 frames are counted and dropped); only messages from
  ``target_system`` are used (others are counted); with a signing key every outgoing
  frame is signed and unsigned or badly signed incoming frames are rejected and counted.
- ENU/FLU inside the project, NED/FRD on the wire. Every conversion happens in this
  module through :mod:`gcs.core.frames`, nowhere else.
- A setpoint holding any non-finite value is not sent (counted in
  ``setpoints_rejected``). NaN appears on the wire only where the MAVLink spec defines
  it as "unknown"/"unset" for a field the caller did not give (vision covariance,
  command position parameters).
- All sends share one lock: pymavlink's sender (sequence number, signing timestamp) is
  not thread-safe. No lock is held across a blocking call.

Vehicle time stamps (``time_boot_ms``) that the GCS sends count from the link's
construction on ``time.monotonic_ns()``; vision time stamps are the caller's mocap
``t_ns // 1000`` (the host's monotonic clock, shared with the simulated vehicles).
"""

from __future__ import annotations

import os

# Must precede the first import of pymavlink.mavutil, which picks the wire protocol from
# it. The dialect module used below is the MAVLink 2 one whatever mavutil picked.
os.environ["MAVLINK20"] = "1"

import collections  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import select  # noqa: E402
import struct  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from gcs.core import frames  # noqa: E402
from gcs.config import Follower  # noqa: E402
from gcs.config import Mavlink as MavlinkConfig  # noqa: E402
from gcs.core.control.position import AttitudeTarget, PositionReference  # noqa: E402
from gcs.core.interfaces import Request, UavStatus  # noqa: E402

log = logging.getLogger("tandem.mavlink")

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# --- modes ------------------------------------------------------------------------------

# PX4 custom_mode: bits 16-23 main mode, bits 24-31 sub mode (px4_custom_mode.h).
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
    9: "SIMPLE",
    10: "TERMINATION",
}
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "AUTO_READY",
    2: "AUTO_TAKEOFF",
    3: "AUTO_LOITER",
    4: "AUTO_MISSION",
    5: "AUTO_RTL",
    6: "AUTO_LAND",
    7: "AUTO_RTGS",
    8: "AUTO_FOLLOW_TARGET",
    9: "AUTO_PRECLAND",
    10: "AUTO_VTOL_TAKEOFF",
}
PX4_POSCTL_SUB_MODES: dict[int, str] = {1: "POSCTL_ORBIT", 2: "POSCTL_SLOW"}
PX4_MAIN_OFFBOARD = 6

# Mode name -> (main, sub), for DO_SET_MODE.
PX4_MODES: dict[str, tuple[int, int]] = {
    **{name: (main, 0) for main, name in PX4_MAIN_MODES.items()},
    **{name: (4, sub) for sub, name in PX4_AUTO_SUB_MODES.items()},
    **{name: (3, sub) for sub, name in PX4_POSCTL_SUB_MODES.items()},
}

# ArduCopter custom_mode numbers (ArduCopter/mode.h).
ARDUCOPTER_MODES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
# ArduPilot modes that take external setpoints (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_*).
ARDUPILOT_OFFBOARD_MODES = frozenset({"GUIDED", "GUIDED_NOGPS"})

_COPTER_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GENERIC,
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_TYPE_COAXIAL,
        mavlink2.MAV_TYPE_HELICOPTER,
        mavlink2.MAV_TYPE_HEXAROTOR,
        mavlink2.MAV_TYPE_OCTOROTOR,
        mavlink2.MAV_TYPE_TRICOPTER,
        mavlink2.MAV_TYPE_DODECAROTOR,
    }
)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode of a main and sub mode."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def autopilot_flavour(autopilot: int) -> str:
    """'px4', 'ardupilot' or 'other' from HEARTBEAT.autopilot (MAV_AUTOPILOT)."""
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return "other"


def _ardupilot_modes(vehicle_type: int) -> dict[int, str]:
    if vehicle_type in _COPTER_TYPES:
        return ARDUCOPTER_MODES
    return mavutil.mode_mapping_bynumber(vehicle_type) or {}


def decode_mode(autopilot: int, vehicle_type: int, custom_mode: int) -> str:
    """The mode name of a HEARTBEAT: PX4 main/sub modes (``AUTO_LAND``, ``OFFBOARD``...),
    ArduPilot's per-vehicle custom modes (``GUIDED``...); ``UNKNOWN(...)`` otherwise."""
    flavour = autopilot_flavour(autopilot)
    if flavour == "px4":
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        if main == 4:
            return PX4_AUTO_SUB_MODES.get(sub, "AUTO")
        if main == 3 and sub in PX4_POSCTL_SUB_MODES:
            return PX4_POSCTL_SUB_MODES[sub]
        return PX4_MAIN_MODES.get(main, f"UNKNOWN({main},{sub})")
    if flavour == "ardupilot":
        return _ardupilot_modes(vehicle_type).get(custom_mode, f"UNKNOWN({custom_mode})")
    return f"UNKNOWN({custom_mode})"


def mode_accepts_setpoints(autopilot: int, vehicle_type: int, custom_mode: int) -> bool:
    """True in PX4 OFFBOARD and ArduPilot GUIDED / GUIDED_NOGPS."""
    flavour = autopilot_flavour(autopilot)
    if flavour == "px4":
        return (custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
    if flavour == "ardupilot":
        return decode_mode(autopilot, vehicle_type, custom_mode) in ARDUPILOT_OFFBOARD_MODES
    return False


# --- results and handles -------------------------------------------------------------

MAV_RESULT_NAMES: dict[int, str] = {
    0: "accepted",
    1: "temporarily_rejected",
    2: "denied",
    3: "unsupported",
    4: "failed",
    5: "in_progress",
    6: "cancelled",
    7: "command_long_only",
    8: "command_int_only",
    9: "unsupported_mav_frame",
}

_IN_PROGRESS_WAIT_S = 3.0
"""After an IN_PROGRESS ack the final ack may take this long (no resends meanwhile)."""


class CommandHandle:
    """The outcome of one command (or parameter request), filled in by the reader thread.

    Poll ``done`` from a control loop; ``wait(timeout_s)`` is for scripts and tests.
    ``result`` is the final MAV_RESULT (None for timeouts and for parameters without
    an answer); ``error`` is None on success, else ``"timeout"``, ``"closed"``,
    ``"superseded"``, a MAV_RESULT name (``"denied"``, ``"temporarily_rejected"``...),
    or a short reason. ``value`` is the parameter value of a parameter request.
    """

    __slots__ = ("name", "command", "result", "error", "value", "progress", "attempts", "sent_ns", "done_ns", "_event")

    def __init__(self, name: str, command: int) -> None:
        self.name = name
        self.command = command
        self.result: int | None = None
        self.error: str | None = None
        self.value: float | int | None = None
        self.progress: int | None = None
        """Percent from the last IN_PROGRESS ack, if any."""
        self.attempts = 0
        self.sent_ns = 0
        """monotonic_ns of the first attempt."""
        self.done_ns = 0
        self._event = threading.Event()

    @property
    def done(self) -> bool:
        return self._event.is_set()

    @property
    def ok(self) -> bool:
        return self._event.is_set() and self.error is None

    @property
    def round_trip_s(self) -> float | None:
        """First send to final answer; None while pending or when never sent."""
        if not self._event.is_set() or not self.sent_ns:
            return None
        return (self.done_ns - self.sent_ns) * 1e-9

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until done (scripts and tests only); returns ``done``."""
        return self._event.wait(timeout_s)

    def _finish(self, *, result: int | None = None, error: str | None = None, value: float | int | None = None) -> None:
        if self._event.is_set():
            return
        self.result = result
        self.error = error
        if value is not None:
            self.value = value
        self.done_ns = time.monotonic_ns()
        self._event.set()

    def __repr__(self) -> str:
        state = "pending" if not self.done else ("ok" if self.ok else f"error={self.error}")
        return f"CommandHandle({self.name}, {state}, result={self.result}, attempts={self.attempts})"


def _failed(name: str, command: int, error: str) -> CommandHandle:
    h = CommandHandle(name, command)
    h._finish(error=error)
    return h


@dataclass(slots=True)
class _PendingCommand:
    handle: CommandHandle
    params: tuple[float, float, float, float, float, float, float]
    timeout_ns: int
    retries_left: int
    confirmation: int
    deadline_ns: int


@dataclass(slots=True)
class _PendingParam:
    handle: CommandHandle
    name: str
    set_value: float | int | None
    """None for a read."""
    param_type: int
    wire_value: float
    timeout_ns: int
    retries_left: int
    deadline_ns: int


# --- status ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkCounters:
    received: int
    """Messages from target_system accepted (any component)."""
    lost: int
    """Missing sequence numbers in those (MAVLink's per-sender seq)."""
    other_system: int
    """Valid messages from other system ids, ignored."""
    bad_signature: int
    """Unsigned or badly signed frames rejected while signing is on."""
    malformed: int
    """Bad CRC, bad length, bad prefix: bytes that are not a MAVLink frame."""
    mavlink1: int
    """MAVLink 1 frames, ignored."""
    unknown_type: int
    """Valid frames of message ids outside pymavlink's dialect, ignored."""
    sent: int
    setpoints_sent: int
    setpoints_rejected: int
    """Setpoints not sent because a value was not finite (or thrust outside 0..1)."""
    commands_sent: int
    """COMMAND_LONG / PARAM_* frames including retries."""


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """A snapshot of one link and its vehicle, in the project's frames (ENU/FLU, SI)."""

    name: str
    target_system: int
    connected: bool
    """A heartbeat from the autopilot is younger than heartbeat_timeout_s."""
    heartbeat_age_s: float
    """inf before the first heartbeat."""
    autopilot: str
    """'px4', 'ardupilot', 'other'; 'unknown' before the first heartbeat."""
    vehicle_type: int
    """MAV_TYPE from the heartbeat (-1 unknown)."""
    armed: bool
    mode: str
    offboard: bool
    """The autopilot accepts external setpoints now (PX4 OFFBOARD, ArduPilot GUIDED/GUIDED_NOGPS)."""
    landed: bool
    """EXTENDED_SYS_STATE says ON_GROUND; without that message: not armed."""
    landed_state: int | None
    """MAV_LANDED_STATE, None when the autopilot sends no EXTENDED_SYS_STATE."""
    system_status: int
    """MAV_STATE from the heartbeat."""
    position_enu_m: Vec3 | None
    velocity_enu_mps: Vec3 | None
    position_age_s: float
    rpy_rad: Vec3 | None
    """ENU/FLU ZYX roll, pitch, yaw."""
    quaternion_wxyz: Quat | None
    """ENU/FLU attitude."""
    body_rates_flu_radps: Vec3 | None
    attitude_age_s: float
    battery_voltage_v: float
    """NaN when unknown."""
    battery_remaining: float
    """0..1, NaN when unknown."""
    link_quality: float
    """Fraction of the target system's frames that arrived over the last few seconds
    (from sequence-number gaps); 0 when nothing arrived."""
    counters: LinkCounters


_QUALITY_WINDOW_S = 5


class _SeqStats:
    """Received/lost frame counts from MAVLink sequence numbers, in 1 s buckets."""

    __slots__ = ("_last", "_buckets", "received", "lost")

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self._buckets: collections.deque[list[int]] = collections.deque(maxlen=_QUALITY_WINDOW_S + 1)
        self.received = 0
        self.lost = 0

    def add(self, component: int, seq: int, now_ns: int) -> None:
        lost = 0
        last = self._last.get(component)
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            # A jump "backwards" (gap >= 128) is a duplicate, a reordered frame or a
            # restarted sender: not counted as loss.
            if gap < 128:
                lost = gap
        self._last[component] = seq
        sec = now_ns // 1_000_000_000
        if not self._buckets or self._buckets[-1][0] != sec:
            self._buckets.append([sec, 0, 0])
        b = self._buckets[-1]
        b[1] += 1
        b[2] += lost
        self.received += 1
        self.lost += lost

    def quality(self, now_ns: int) -> float:
        oldest = now_ns // 1_000_000_000 - _QUALITY_WINDOW_S
        rx = lost = 0
        for sec, r, lo in self._buckets:
            if sec > oldest:
                rx += r
                lost += lo
        return rx / (rx + lost) if rx else 0.0


# --- helpers ---------------------------------------------------------------------------

_SIGNING_EPOCH_S = 1420070400  # 2015-01-01 00:00:00 UTC, MAVLink 2 signing's epoch


def _signing_now() -> int:
    """MAVLink 2 signing timestamp: 10 us units since the signing epoch."""
    return int((time.time() - _SIGNING_EPOCH_S) * 100_000)


def _finite(*values: float) -> bool:
    # A NaN or inf anywhere makes the sum NaN or inf: one test instead of one per value
    # (values near 1e308 overflow and are refused too, which is fine for setpoints).
    try:
        return math.isfinite(sum(values))
    except TypeError:
        return False


def _pymavlink_device(url: str) -> tuple[str, int]:
    """Config URL -> (pymavlink device, baud). ``udp:H:P`` means the autopilot listens at
    H:P (pymavlink ``udpout``)."""
    scheme, sep, rest = url.partition(":")
    if not sep or not rest:
        raise ValueError(f"MAVLink URL {url!r}: expected scheme:address")
    if scheme in ("udp", "udpout", "udpin", "tcp"):
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise ValueError(f"MAVLink URL {url!r}: expected {scheme}:HOST:PORT")
        return (f"udpout:{rest}" if scheme == "udp" else url), 0
    if scheme == "serial":
        dev, sep, baud = rest.rpartition(":")
        if not sep or not dev or not baud.isdigit():
            raise ValueError(f"MAVLink URL {url!r}: expected serial:DEVICE:BAUD")
        return dev, int(baud)
    raise ValueError(f"MAVLink URL {url!r}: unknown scheme {scheme!r} (udp, udpout, udpin, tcp, serial)")


_PARAM_INT_TYPES = frozenset(
    {
        mavlink2.MAV_PARAM_TYPE_UINT8,
        mavlink2.MAV_PARAM_TYPE_INT8,
        mavlink2.MAV_PARAM_TYPE_UINT16,
        mavlink2.MAV_PARAM_TYPE_INT16,
        mavlink2.MAV_PARAM_TYPE_UINT32,
        mavlink2.MAV_PARAM_TYPE_INT32,
    }
)

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK).
_PT_IGNORE_POS = 0x007
_PT_IGNORE_VEL = 0x038
_PT_IGNORE_ACC = 0x1C0
_PT_IGNORE_YAW = 0x400
_PT_IGNORE_YAW_RATE = 0x800
# SET_ATTITUDE_TARGET type_mask: ignore body roll rate (bit 0) and pitch rate (bit 1).
_AT_IGNORE_ROLL_PITCH_RATES = 0x03

_SELECT_S = 0.02
"""Longest the reader waits for bytes: bounds close() latency and timer jitter."""
_HEARTBEAT_PERIOD_NS = 1_000_000_000
_WARN_EVERY_S = 5.0


class MavlinkLink:
    """The GCS side of one autopilot link. See the module docstring for the rules.

    ``url`` as in config: ``udp:H:P`` (the autopilot listens at H:P), ``udpin:H:P`` (we
    listen, the autopilot sends to us), ``tcp:H:P``, ``serial:/dev/ttyX:BAUD``.
    """

    def __init__(
        self,
        url: str,
        *,
        target_system: int,
        target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1,
        source_system: int = 255,
        source_component: int = 190,
        signing_key: bytes | None = None,
        heartbeat_timeout_s: float = 3.0,
        command_timeout_s: float = 0.5,
        command_retries: int = 3,
        name: str = "",
    ) -> None:
        self._device, self._baud = _pymavlink_device(url)
        if not 1 <= target_system <= 255:
            raise ValueError(f"target_system {target_system} outside 1..255")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")
        if heartbeat_timeout_s <= 0 or command_timeout_s <= 0 or command_retries < 0:
            raise ValueError("heartbeat_timeout_s and command_timeout_s must be > 0, command_retries >= 0")
        self.url = url
        self.name = name or f"sysid{target_system}"
        self.target_system = target_system
        self.target_component = target_component
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self._signing_key = signing_key
        self._t0_ns = time.monotonic_ns()

        self._conn: Any = None
        self._datagrams = False
        # The encoder exists from the start so that a send before open() is a refused
        # send (False), not an AttributeError; open() gives it the transport.
        self._tx: Any = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._rx: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()  # state shared by the reader thread and callers
        self._accepting = False
        """Commands are taken (set under _lock; False before open and from close on)."""

        self._latest: dict[str, tuple[Any, int]] = {}
        self._hb_ns = 0
        self._autopilot = -1
        self._vehicle_type = -1
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = 0
        self._was_connected = False
        self._seq = _SeqStats()
        self._pending: dict[int, _PendingCommand] = {}
        self._pending_params: dict[str, _PendingParam] = {}
        self._n_other_system = 0
        self._n_bad_signature = 0
        self._n_malformed = 0
        self._n_unknown = 0
        self._n_mavlink1 = 0
        self._n_sent = 0
        self._n_setpoints = 0
        self._n_rejected = 0
        self._n_commands = 0
        self._warned: dict[str, float] = {}

        self.last_setpoint_ns = 0
        self.last_tx_seq = 0
        self.last_setpoint_seq = -1
        """monotonic_ns right after the newest setpoint left (for latency benchmarks)."""
        self.last_vision_ns = 0
        """monotonic_ns right after the newest vision pose left."""

    @classmethod
    def from_config(cls, follower: Follower, mavlink_cfg: MavlinkConfig) -> MavlinkLink:
        """A link for a ``[[team.followers]]`` entry with the ``[mavlink]`` section."""
        key = bytes.fromhex(mavlink_cfg.signing_key_hex) if mavlink_cfg.signing_key_hex else None
        return cls(
            follower.mavlink,
            target_system=follower.sysid,
            source_system=mavlink_cfg.gcs_sysid,
            source_component=mavlink_cfg.gcs_compid,
            signing_key=key,
            heartbeat_timeout_s=mavlink_cfg.heartbeat_timeout_s,
            command_timeout_s=mavlink_cfg.command_timeout_s,
            command_retries=mavlink_cfg.command_retries,
            name=follower.name,
        )

    # --- lifetime ----------------------------------------------------------------------

    def open(self) -> MavlinkLink:
        """Open the transport and start the reader thread (what ``with`` does)."""
        if self._thread is not None:
            raise RuntimeError(f"link {self.name} is already open")
        conn = mavutil.mavlink_connection(
            self._device,
            baud=self._baud or 115200,
            source_system=self.source_system,
            source_component=self.source_component,
        )
        try:
            # Our own MAVLink 2 sender and parser, whatever dialect mavutil loaded; the
            # connection object is only the transport.
            tx = mavlink2.MAVLink(conn, srcSystem=self.source_system, srcComponent=self.source_component)
            rx = mavlink2.MAVLink(None, srcSystem=self.source_system, srcComponent=self.source_component)
            rx.robust_parsing = True
            if self._signing_key is not None:
                for m in (tx, rx):
                    m.signing.secret_key = self._signing_key
                    m.signing.link_id = 0
                    m.signing.timestamp = _signing_now()
                    m.signing.allow_unsigned_callback = None
                tx.signing.sign_outgoing = True
            self._conn, self._tx, self._rx = conn, tx, rx
            self._datagrams = isinstance(conn, mavutil.mavudp)
            with self._lock:
                self._accepting = True
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"mavlink-{self.name}", daemon=True)
            self._thread.start()
        except BaseException:
            with self._lock:
                self._accepting = False
            self._thread = None
            self._conn = None
            conn.close()
            raise
        return self

    def close(self) -> None:
        """Stop and join the reader thread, fail pending commands, close the transport."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout=2.0)
        if thread.is_alive():
            log.error("link %s: reader thread did not stop within 2 s", self.name)
        with self._lock:
            self._accepting = False
            pending = [p.handle for p in self._pending.values()] + [p.handle for p in self._pending_params.values()]
            self._pending.clear()
            self._pending_params.clear()
        for h in pending:
            h._finish(error="closed")
        with self._send_lock:
            try:
                self._conn.close()
            except OSError:
                pass

    def __enter__(self) -> MavlinkLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._thread is not None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The local (host, port) of a UDP/TCP link, for diagnostics."""
        port = getattr(self._conn, "port", None)
        try:
            return port.getsockname() if port is not None else None
        except (OSError, AttributeError):
            return None

    def __repr__(self) -> str:
        return f"MavlinkLink({self.url!r}, target_system={self.target_system}, name={self.name!r})"

    # --- reader thread -----------------------------------------------------------------

    def _run(self) -> None:
        conn = self._conn
        fd = getattr(conn, "fd", None)
        stream = isinstance(conn, mavutil.mavtcp)
        eof = False
        next_hb_ns = time.monotonic_ns()
        while not self._stop.is_set():
            try:
                now = time.monotonic_ns()
                if now >= next_hb_ns:
                    self._send_heartbeat()
                    next_hb_ns = max(next_hb_ns + _HEARTBEAT_PERIOD_NS, now + _HEARTBEAT_PERIOD_NS // 2)
                deadline = self._service_pending(now)
                self._check_connection()
                wait_s = min(_SELECT_S, max(0.0, (min(deadline, next_hb_ns) - time.monotonic_ns()) * 1e-9))
                if fd is None or eof:
                    self._stop.wait(wait_s)
                    continue
                readable, _, _ = select.select([fd], [], [], wait_s)
                if readable and not self._drain() and stream:
                    eof = True
                    log.warning("link %s: TCP connection closed by the autopilot", self.name)
            except Exception:  # the reader must survive anything a peer sends
                self._warn("reader", "link %s: reader error", self.name, exc_info=True)
                self._stop.wait(_SELECT_S)

    def _drain(self) -> bool:
        """Read what is there; returns False when a readable transport gave no bytes."""
        conn, rx = self._conn, self._rx
        got = False
        for _ in range(256):
            try:
                data = conn.recv(4096)
            except OSError as exc:
                self._warn("recv", "link %s: receive error: %s", self.name, exc)
                return got
            if not data:
                return got
            got = True
            now = time.monotonic_ns()
            msgs = rx.parse_buffer(data)
            if msgs:
                for m in msgs:
                    self._dispatch(m, now)
            if self._datagrams and rx.buf_len():
                # A UDP datagram carries whole frames: a truncated one must not swallow
                # the start of the next datagram.
                self._n_malformed += 1
                self._reset_parser()
        return got

    def _reset_parser(self) -> None:
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink2.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def _dispatch(self, m: Any, now: int) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            reason = getattr(m, "reason", "")
            if "signature" in reason:
                self._n_bad_signature += 1
                self._warn("sig", "link %s: rejected a frame: %s", self.name, reason)
            else:
                self._n_malformed += 1
                self._warn("bad", "link %s: malformed frame: %s", self.name, reason)
            return
        buf = m.get_msgbuf()
        if buf[0] == mavlink2.PROTOCOL_MARKER_V1:
            self._n_mavlink1 += 1
            self._warn("v1", "link %s: ignoring MAVLink 1 frames (MAVLink 2 only)", self.name)
            return
        unknown = m.get_msgId() < 0
        if unknown:
            # Not in our dialect (e.g. newer than pymavlink): the header still says who sent it.
            src, comp, seq = (buf[5], buf[6], buf[4]) if len(buf) > 6 else (0, 0, 0)
        else:
            src, comp, seq = m.get_srcSystem(), m.get_srcComponent(), m.get_seq()
        if src != self.target_system:
            self._n_other_system += 1
            return
        with self._lock:
            self._seq.add(comp, seq, now)
        if unknown:
            self._n_unknown += 1
            return
        if comp != self.target_component:
            return
        if mtype == "HEARTBEAT":
            if m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                return  # a GCS or companion-computer heartbeat, not the autopilot's
            with self._lock:
                self._latest[mtype] = (m, now)
                self._hb_ns = now
                self._autopilot = m.autopilot
                self._vehicle_type = m.type
                self._base_mode = m.base_mode
                self._custom_mode = m.custom_mode
                self._system_status = m.system_status
            return
        if mtype == "COMMAND_ACK":
            self._on_ack(m)
        elif mtype == "PARAM_VALUE":
            self._on_param_value(m)
        elif mtype == "STATUSTEXT":
            log.info("link %s: autopilot says: %s", self.name, m.text)
        with self._lock:
            self._latest[mtype] = (m, now)

    def _check_connection(self) -> None:
        connected = self._hb_ns != 0 and time.monotonic_ns() - self._hb_ns < self.heartbeat_timeout_s * 1e9
        if connected != self._was_connected:
            self._was_connected = connected
            if connected:
                log.info("link %s: heartbeat from sysid %d (%s)", self.name, self.target_system, autopilot_flavour(self._autopilot))
            else:
                log.warning("link %s: no heartbeat for %.1f s: link lost", self.name, self.heartbeat_timeout_s)

    def _warn(self, key: str, fmt: str, *args: object, exc_info: bool = False) -> bool:
        """log.warning at most every few seconds per key; True when it logged."""
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) < _WARN_EVERY_S:
            return False
        self._warned[key] = now
        log.warning(fmt, *args, exc_info=exc_info)
        return True

    # --- sending -----------------------------------------------------------------------

    def _time_boot_ms(self) -> int:
        return ((time.monotonic_ns() - self._t0_ns) // 1_000_000) & 0xFFFFFFFF

    def _send(self, msg: Any, *, command: bool = False) -> int:
        """Send one message; returns monotonic_ns after it left (0 when the link is closed)."""
        with self._send_lock:
            tx = self._tx
            if tx is None or self._thread is None:
                return 0
            if tx.signing.sign_outgoing:
                # Keep the signing clock on wall time: a timestamp that lags by over a
                # minute is refused by a receiver that sees us as a new stream.
                ts = _signing_now()
                if ts > tx.signing.timestamp:
                    tx.signing.timestamp = ts
            tx.send(msg)
            self.last_tx_seq = (tx.seq - 1) & 0xFF  # the packet's MAVLink seq (for tracing)
            self._n_sent += 1
            if command:
                self._n_commands += 1
            return time.monotonic_ns()

    def _send_heartbeat(self) -> None:
        self._send(
            self._tx.heartbeat_encode(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
            )
        )

    # --- setpoints (caller's loop) ---------------------------------------------------------

    def _reject_setpoint(self, what: str) -> bool:
        self._n_rejected += 1
        self._warn("nan", "link %s: %s with a non-finite or out-of-range value not sent", self.name, what)
        return False

    def send_attitude_target(self, target: AttitudeTarget) -> bool:
        """SET_ATTITUDE_TARGET from an ENU/FLU attitude: NED/FRD quaternion (roll kept,
        pitch and yaw rate negated, yaw = 90 deg - ENU yaw), thrust, body yaw rate =
        -ENU yaw rate (FRD z points down; exact when level, where the heading rate and the
        body z rate agree), roll/pitch rates ignored. Returns True when sent."""
        r, p, y, thrust, yr = target.roll_rad, target.pitch_rad, target.yaw_rad, target.thrust, target.yaw_rate_radps
        if not _finite(r, p, y, thrust, yr) or not 0.0 <= thrust <= 1.0:
            return self._reject_setpoint("attitude target")
        q = frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(r, p, y))
        msg = self._tx.set_attitude_target_encode(
            self._time_boot_ms(),
            self.target_system,
            self.target_component,
            _AT_IGNORE_ROLL_PITCH_RATES,
            q,
            0.0,
            0.0,
            -yr,
            thrust,
        )
        t = self._send(msg)
        if t:
            self._n_setpoints += 1
            self.last_setpoint_ns = t
            self.last_setpoint_seq = self.last_tx_seq
        return bool(t)

    def send_position_target(self, ref: PositionReference) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) from an ENU reference.

        Position, velocity and acceleration feed-forward go out in NED; yaw as NED
        heading, yaw rate negated. A field that is None is marked ignored in type_mask.
        """
        mask = 0
        pos, vel, acc = ref.position_m, ref.velocity_mps, ref.accel_mps2
        yaw, yaw_rate = ref.yaw_rad, ref.yaw_rate_radps
        values: list[float] = []
        if pos is None:
            mask |= _PT_IGNORE_POS
            pos = (0.0, 0.0, 0.0)
        else:
            values.extend(pos)
        if vel is None:
            mask |= _PT_IGNORE_VEL
            vel = (0.0, 0.0, 0.0)
        else:
            values.extend(vel)
        if acc is None:
            mask |= _PT_IGNORE_ACC
            acc = (0.0, 0.0, 0.0)
        else:
            values.extend(acc)
        if yaw is None:
            mask |= _PT_IGNORE_YAW
            yaw = 0.5 * math.pi  # ENU of NED 0; ignored
        else:
            values.append(yaw)
        if yaw_rate is None:
            mask |= _PT_IGNORE_YAW_RATE
            yaw_rate = 0.0
        else:
            values.append(yaw_rate)
        if not _finite(*values) or len(values) == 0:
            return self._reject_setpoint("position target")
        pn, vn, an = frames.enu_to_ned(pos), frames.enu_to_ned(vel), frames.enu_to_ned(acc)
        msg = self._tx.set_position_target_local_ned_encode(
            self._time_boot_ms(),
            self.target_system,
            self.target_component,
            mavlink2.MAV_FRAME_LOCAL_NED,
            mask,
            pn[0],
            pn[1],
            pn[2],
            vn[0],
            vn[1],
            vn[2],
            an[0],
            an[1],
            an[2],
            frames.yaw_enu_to_ned(yaw),
            -yaw_rate,
        )
        t = self._send(msg)
        if t:
            self._n_setpoints += 1
            self.last_setpoint_ns = t
            self.last_setpoint_seq = self.last_tx_seq
        return bool(t)

    def _pose_ned(self, position_m: Sequence[float], quaternion_wxyz: Sequence[float]) -> tuple[Vec3, Quat] | None:
        if len(position_m) != 3 or len(quaternion_wxyz) != 4 or not _finite(*position_m, *quaternion_wxyz):
            return None
        try:
            q = frames.quat_enu_flu_to_ned_frd(frames.quat_normalize(quaternion_wxyz))
        except ValueError:
            return None
        return frames.enu_to_ned(position_m), q

    def send_vision_pose(
        self,
        t_ns: int,
        position_m: Sequence[float],
        quaternion_wxyz: Sequence[float],
        *,
        position_variance_m2: float | None = None,
        angle_variance_rad2: float | None = None,
        reset_counter: int = 0,
    ) -> bool:
        """VISION_POSITION_ESTIMATE of a mocap pose (ENU position, ENU/FLU wxyz) taken at
        ``t_ns`` (mid-exposure, monotonic): NED position, NED/FRD roll/pitch/yaw.

        Without variances the covariance is sent as "unknown" (NaN first element, as
        the spec defines), so the autopilot uses its own noise parameters.
        """
        pose = self._pose_ned(position_m, quaternion_wxyz)
        if pose is None or t_ns < 0:
            return self._reject_setpoint("vision pose")
        pn, q = pose
        roll, pitch, yaw = frames.euler_from_quat(q)
        cov = self._pose_covariance(position_variance_m2, angle_variance_rad2)
        if cov is None:
            return self._reject_setpoint("vision pose")
        msg = self._tx.vision_position_estimate_encode(
            t_ns // 1000, pn[0], pn[1], pn[2], roll, pitch, yaw, cov, reset_counter & 0xFF
        )
        t = self._send(msg)
        if t:
            self.last_vision_ns = t
        return bool(t)

    @staticmethod
    def _pose_covariance(pos_var: float | None, ang_var: float | None) -> list[float] | None:
        cov = [0.0] * 21
        if pos_var is None and ang_var is None:
            cov[0] = math.nan  # "unknown" per the MAVLink spec
            return cov
        pv = pos_var if pos_var is not None else 0.0
        av = ang_var if ang_var is not None else 0.0
        if not _finite(pv, av) or pv < 0 or av < 0:
            return None
        # Upper triangle of the 6x6 (x, y, z, roll, pitch, yaw), row-major: diagonal indices.
        for i, idx in enumerate((0, 6, 11, 15, 18, 20)):
            cov[idx] = pv if i < 3 else av
        return cov

    def send_odometry(
        self,
        t_ns: int,
        position_m: Sequence[float],
        quaternion_wxyz: Sequence[float],
        velocity_mps: Sequence[float] | None = None,
        body_rates_flu_radps: Sequence[float] | None = None,
        *,
        frame_id: int = mavlink2.MAV_FRAME_LOCAL_FRD,
        position_variance_m2: float | None = None,
        angle_variance_rad2: float | None = None,
        reset_counter: int = 0,
        quality_percent: int = 100,
    ) -> bool:
        """ODOMETRY of a mocap pose: pose in ``frame_id`` (LOCAL_FRD: the project's world
        turned to z-down, i.e. NED axes; use MAV_FRAME_LOCAL_NED when the mocap's +x is
        surveyed to true east), velocity (ENU world, optional) and rates (FLU, optional)
        in MAV_FRAME_BODY_FRD. Unknown velocity/rates go out as NaN, the spec's "unknown".
        """
        pose = self._pose_ned(position_m, quaternion_wxyz)
        if pose is None or t_ns < 0:
            return self._reject_setpoint("odometry")
        pn, q = pose
        nan3 = (math.nan, math.nan, math.nan)
        if velocity_mps is not None:
            if len(velocity_mps) != 3 or not _finite(*velocity_mps):
                return self._reject_setpoint("odometry")
            v_body = frames.quat_rotate(frames.quat_conjugate(q), frames.enu_to_ned(velocity_mps))
        else:
            v_body = nan3
        if body_rates_flu_radps is not None:
            if len(body_rates_flu_radps) != 3 or not _finite(*body_rates_flu_radps):
                return self._reject_setpoint("odometry")
            w = frames.flu_to_frd(body_rates_flu_radps)
        else:
            w = nan3
        cov = self._pose_covariance(position_variance_m2, angle_variance_rad2)
        if cov is None:
            return self._reject_setpoint("odometry")
        vel_cov = [0.0] * 21
        vel_cov[0] = math.nan
        msg = self._tx.odometry_encode(
            t_ns // 1000,
            frame_id,
            mavlink2.MAV_FRAME_BODY_FRD,
            pn[0],
            pn[1],
            pn[2],
            q,
            v_body[0],
            v_body[1],
            v_body[2],
            w[0],
            w[1],
            w[2],
            cov,
            vel_cov,
            reset_counter & 0xFF,
            mavlink2.MAV_ESTIMATOR_TYPE_MOCAP,
            max(-1, min(100, int(quality_percent))),
        )
        t = self._send(msg)
        if t:
            self.last_vision_ns = t
        return bool(t)

    # --- commands ----------------------------------------------------------------------

    def command_long(
        self,
        command: int,
        params: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
        name: str = "",
    ) -> CommandHandle:
        """Send COMMAND_LONG; returns at once with a handle the reader thread completes.

        No ACK within ``timeout_s`` resends with confirmation + 1, up to ``retries``
        times; an IN_PROGRESS ACK extends the wait (no resends). A new command with the
        same id supersedes a pending one (the protocol allows one in flight per id).
        """
        if not name:
            entry = mavlink2.enums["MAV_CMD"].get(command)
            name = entry.name if entry is not None else str(command)
        if len(params) > 7:
            raise ValueError("command_long takes at most 7 params")
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        timeout_ns = int((self.command_timeout_s if timeout_s is None else timeout_s) * 1e9)
        n_retries = self.command_retries if retries is None else retries
        h = CommandHandle(name, command)
        with self._lock:
            if not self._accepting:
                return _failed(name, command, "closed")
            msg = self._tx.command_long_encode(self.target_system, self.target_component, command, 0, *p)
            old = self._pending.pop(command, None)
            h.attempts = 1
            h.sent_ns = time.monotonic_ns()
            self._pending[command] = _PendingCommand(h, p, timeout_ns, n_retries, 0, h.sent_ns + timeout_ns)  # type: ignore[arg-type]
        if old is not None:
            old.handle._finish(error="superseded")
        self._send(msg, command=True)
        return h

    def _on_ack(self, m: Any) -> None:
        tgt_sys = getattr(m, "target_system", 0)
        tgt_comp = getattr(m, "target_component", 0)
        if (tgt_sys and tgt_sys != self.source_system) or (tgt_comp and tgt_comp != self.source_component):
            return  # an answer to another GCS
        with self._lock:
            p = self._pending.get(m.command)
            if p is None:
                return
            if m.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                p.handle.progress = m.progress
                p.retries_left = 0
                p.deadline_ns = time.monotonic_ns() + max(p.timeout_ns, int(_IN_PROGRESS_WAIT_S * 1e9))
                return
            del self._pending[m.command]
        error = None if m.result == mavlink2.MAV_RESULT_ACCEPTED else MAV_RESULT_NAMES.get(m.result, f"result_{m.result}")
        p.handle._finish(result=m.result, error=error)

    def _service_pending(self, now: int) -> int:
        """Resend or time out what is due; returns the next deadline (monotonic ns)."""
        resend: list[Any] = []
        expired: list[CommandHandle] = []
        next_deadline = now + 10**9
        with self._lock:
            for cmd, p in list(self._pending.items()):
                if now >= p.deadline_ns:
                    if p.retries_left > 0:
                        p.retries_left -= 1
                        p.confirmation = (p.confirmation + 1) & 0xFF
                        p.deadline_ns = now + p.timeout_ns
                        p.handle.attempts += 1
                        resend.append(
                            self._tx.command_long_encode(
                                self.target_system, self.target_component, cmd, p.confirmation, *p.params
                            )
                        )
                    else:
                        del self._pending[cmd]
                        expired.append(p.handle)
                        continue
                next_deadline = min(next_deadline, p.deadline_ns)
            for key, pp in list(self._pending_params.items()):
                if now >= pp.deadline_ns:
                    if pp.retries_left > 0:
                        pp.retries_left -= 1
                        pp.deadline_ns = now + pp.timeout_ns
                        pp.handle.attempts += 1
                        resend.append(self._param_msg(pp))
                    else:
                        del self._pending_params[key]
                        expired.append(pp.handle)
                        continue
                next_deadline = min(next_deadline, pp.deadline_ns)
        for h in expired:
            h._finish(error="timeout")
        for msg in resend:
            self._send(msg, command=True)
        return next_deadline

    # --- convenience commands ------------------------------------------------------------

    def arm(self) -> CommandHandle:
        return self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), name="arm")

    def disarm(self, force: bool = False) -> CommandHandle:
        """Disarm; ``force`` (param2 = 21196) disarms in flight too: motors stop."""
        return self.command_long(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0), name="disarm"
        )

    def set_mode(self, mode: str) -> CommandHandle:
        """MAV_CMD_DO_SET_MODE to a mode name of the autopilot's flavour (PX4 names such as
        ``OFFBOARD``/``AUTO_LAND``, ArduPilot names such as ``GUIDED``). Needs a heartbeat
        first, to know the flavour."""
        with self._lock:
            autopilot, vtype = self._autopilot, self._vehicle_type
        flavour = autopilot_flavour(autopilot) if autopilot >= 0 else "unknown"
        base = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        label = f"set_mode {mode}"
        if flavour == "px4":
            if mode not in PX4_MODES:
                return _failed(label, mavlink2.MAV_CMD_DO_SET_MODE, f"unknown PX4 mode {mode!r}")
            main, sub = PX4_MODES[mode]
            return self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, (base, float(main), float(sub)), name=label)
        if flavour == "ardupilot":
            numbers = {v: k for k, v in _ardupilot_modes(vtype).items()}
            if mode not in numbers:
                return _failed(label, mavlink2.MAV_CMD_DO_SET_MODE, f"unknown ArduPilot mode {mode!r}")
            return self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, (base, float(numbers[mode])), name=label)
        return _failed(label, mavlink2.MAV_CMD_DO_SET_MODE, f"autopilot flavour {flavour}: no heartbeat yet or unsupported")

    def set_mode_offboard(self, *, nogps: bool = False) -> CommandHandle:
        """The mode that takes external setpoints: PX4 OFFBOARD (main mode 6);
        ArduPilot GUIDED (4), or GUIDED_NOGPS (20) with ``nogps``.

        ArduCopter's GUIDED takes both attitude and position targets but needs a
        position estimate (mocap vision gives one); GUIDED_NOGPS takes attitude targets
        only. (ArduCopter reads SET_ATTITUDE_TARGET.thrust as thrust only with
        GUID_OPTIONS bit 3; otherwise as a climb rate.)
        """
        with self._lock:
            flavour = autopilot_flavour(self._autopilot) if self._autopilot >= 0 else "unknown"
        if flavour == "ardupilot":
            return self.set_mode("GUIDED_NOGPS" if nogps else "GUIDED")
        return self.set_mode("OFFBOARD")

    def land(self) -> CommandHandle:
        """MAV_CMD_NAV_LAND here (yaw, latitude, longitude unset: NaN per the spec)."""
        return self.command_long(mavlink2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.0), name="land")

    def takeoff(self, alt_m: float) -> CommandHandle:
        """MAV_CMD_NAV_TAKEOFF. ``alt_m`` goes out as param7 unchanged: ArduPilot reads
        it relative to home, PX4 as AMSL (NaN there means PX4's MIS_TAKEOFF_ALT)."""
        return self.command_long(
            mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, float(alt_m)), name="takeoff"
        )

    def set_message_interval(self, msg_id: int, hz: float | None) -> CommandHandle:
        """Stream ``msg_id`` at ``hz``; 0 stops it, None restores the autopilot's default."""
        if hz is None:
            interval_us = 0.0
        elif hz <= 0:
            interval_us = -1.0
        else:
            interval_us = 1e6 / hz
        return self.command_long(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval_us), name=f"set_message_interval {msg_id}"
        )

    def request_message(self, msg_id: int) -> CommandHandle:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends ``msg_id`` once (see ``message()``)."""
        return self.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, (float(msg_id),), name=f"request_message {msg_id}")

    def execute(self, request: Request) -> CommandHandle:
        """The station's 'offboard' | 'arm' | 'disarm' | 'land' as commands."""
        if request.vehicle != self.name:
            return _failed(request.action, -1, f"request for {request.vehicle!r} on link {self.name!r}")
        if request.action == "offboard":
            return self.set_mode_offboard()
        if request.action == "arm":
            return self.arm()
        if request.action == "disarm":
            return self.disarm()
        if request.action == "land":
            return self.land()
        return _failed(request.action, -1, f"unknown action {request.action!r}")

    # --- parameters ----------------------------------------------------------------------

    def _is_px4(self) -> bool:
        return self._autopilot == mavlink2.MAV_AUTOPILOT_PX4

    def _encode_param(self, value: float | int, param_type: int) -> float:
        if param_type in _PARAM_INT_TYPES:
            if self._is_px4():  # PX4 copies integer bytes into the float (PARAM_ENCODE_BYTEWISE)
                return struct.unpack("<f", struct.pack("<i", int(value)))[0]
            return float(int(value))
        return float(value)

    def _decode_param(self, wire: float, param_type: int) -> float | int:
        if param_type in _PARAM_INT_TYPES:
            if self._is_px4():
                return struct.unpack("<i", struct.pack("<f", wire))[0]
            return int(wire)
        return wire

    def _param_msg(self, pp: _PendingParam) -> Any:
        pid = pp.name.encode("ascii")
        if pp.set_value is None:
            return self._tx.param_request_read_encode(self.target_system, self.target_component, pid, -1)
        return self._tx.param_set_encode(self.target_system, self.target_component, pid, pp.wire_value, pp.param_type)

    def _param_request(self, name: str, set_value: float | int | None, param_type: int | None) -> CommandHandle:
        label = f"set_param {name}" if set_value is not None else f"get_param {name}"
        if not name or len(name) > 16 or not name.isascii():
            return _failed(label, -1, "parameter names are 1..16 ASCII characters")
        if param_type is None:
            param_type = (
                mavlink2.MAV_PARAM_TYPE_INT32
                if isinstance(set_value, int) and not isinstance(set_value, float)
                else mavlink2.MAV_PARAM_TYPE_REAL32
            )
        wire = 0.0
        if set_value is not None:
            if not _finite(float(set_value)):
                return _failed(label, -1, "non-finite value")
            wire = self._encode_param(set_value, param_type)
        timeout_ns = int(self.command_timeout_s * 1e9)
        h = CommandHandle(label, -1)
        pp = _PendingParam(h, name, set_value, param_type, wire, timeout_ns, self.command_retries, 0)
        with self._lock:
            if not self._accepting:
                return _failed(label, -1, "closed")
            old = self._pending_params.pop(name, None)
            h.attempts = 1
            h.sent_ns = time.monotonic_ns()
            pp.deadline_ns = h.sent_ns + timeout_ns
            self._pending_params[name] = pp
        if old is not None:
            old.handle._finish(error="superseded")
        self._send(self._param_msg(pp), command=True)
        return h

    def set_param(self, name: str, value: float | int, *, param_type: int | None = None) -> CommandHandle:
        """PARAM_SET, resolved by the PARAM_VALUE echo. An int is sent as INT32 unless
        ``param_type`` says otherwise (PX4 byte-wise encoding, ArduPilot cast). The handle
        fails with ``"rejected"`` when the echoed value differs (the autopilot kept its
        value); ``value`` is what the autopilot now holds."""
        return self._param_request(name, value, param_type)

    def get_param(self, name: str) -> CommandHandle:
        """PARAM_REQUEST_READ by name; the handle's ``value`` is the autopilot's."""
        return self._param_request(name, None, None)

    def _on_param_value(self, m: Any) -> None:
        name = m.param_id
        with self._lock:
            pp = self._pending_params.pop(name, None)
        if pp is None:
            return
        value = self._decode_param(m.param_value, m.param_type)
        if pp.set_value is None:
            pp.handle._finish(result=mavlink2.MAV_RESULT_ACCEPTED, value=value)
            return
        # Compare the float32 bytes the wire carries: 0.1 matches its echo, and PX4's
        # byte-wise integers compare exactly.
        if struct.pack("<f", pp.wire_value) == struct.pack("<f", m.param_value):
            pp.handle._finish(result=mavlink2.MAV_RESULT_ACCEPTED, value=value)
        else:
            pp.handle._finish(result=mavlink2.MAV_RESULT_DENIED, error="rejected", value=value)

    # --- status ------------------------------------------------------------------------

    def message(self, mtype: str) -> Any | None:
        """The newest message of a type (e.g. ``"BATTERY_STATUS"``) from the autopilot."""
        with self._lock:
            entry = self._latest.get(mtype)
        return entry[0] if entry else None

    def message_age_s(self, mtype: str) -> float:
        with self._lock:
            entry = self._latest.get(mtype)
        return (time.monotonic_ns() - entry[1]) * 1e-9 if entry else math.inf

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until a heartbeat arrives (scripts and tests only)."""
        end = time.monotonic() + timeout_s
        while True:
            if self.status().connected:
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)

    def status(self) -> LinkStatus:
        now = time.monotonic_ns()
        with self._lock:
            hb_ns, autopilot, vtype = self._hb_ns, self._autopilot, self._vehicle_type
            base_mode, custom_mode, sys_status = self._base_mode, self._custom_mode, self._system_status
            latest = dict(self._latest)
            quality = self._seq.quality(now)
            received, lost = self._seq.received, self._seq.lost

        def age(entry: tuple[Any, int] | None) -> float:
            return (now - entry[1]) * 1e-9 if entry else math.inf

        hb_age = (now - hb_ns) * 1e-9 if hb_ns else math.inf
        connected = hb_age < self.heartbeat_timeout_s
        has_hb = hb_ns != 0
        armed = has_hb and bool(base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        mode = decode_mode(autopilot, vtype, custom_mode) if has_hb else "UNKNOWN"
        offboard = has_hb and mode_accepts_setpoints(autopilot, vtype, custom_mode)

        ess = latest.get("EXTENDED_SYS_STATE")
        landed_state = ess[0].landed_state if ess else None
        if landed_state is not None and landed_state != mavlink2.MAV_LANDED_STATE_UNDEFINED:
            landed = landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
        else:
            landed = not armed

        lpn = latest.get("LOCAL_POSITION_NED")
        pos = vel = None
        if lpn:
            m = lpn[0]
            pos = frames.ned_to_enu((m.x, m.y, m.z))
            vel = frames.ned_to_enu((m.vx, m.vy, m.vz))

        att, attq = latest.get("ATTITUDE"), latest.get("ATTITUDE_QUATERNION")
        rpy = quat = rates = None
        src = attq if attq and (not att or attq[1] >= att[1]) else att
        if src:
            m = src[0]
            if src is attq:
                q_ned = (m.q1, m.q2, m.q3, m.q4)
            else:
                q_ned = frames.quat_from_euler(m.roll, m.pitch, m.yaw)
            try:
                quat = frames.quat_ned_frd_to_enu_flu(q_ned)
                rpy = frames.euler_from_quat(quat)
                rates = frames.frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed))
            except ValueError:
                quat = rpy = rates = None

        volt, remaining = math.nan, math.nan
        sys_st, bat = latest.get("SYS_STATUS"), latest.get("BATTERY_STATUS")
        if bat and (not sys_st or bat[1] >= sys_st[1]):
            m = bat[0]
            # Per-cell voltages, unused cells UINT16_MAX; or the total alone in cell 0.
            cells = [v for v in m.voltages if v != 0xFFFF]
            if cells:
                volt = sum(cells) * 1e-3
            if m.battery_remaining >= 0:
                remaining = m.battery_remaining * 1e-2
        elif sys_st:
            m = sys_st[0]
            if m.voltage_battery != 0xFFFF:
                volt = m.voltage_battery * 1e-3
            if m.battery_remaining >= 0:
                remaining = m.battery_remaining * 1e-2

        counters = LinkCounters(
            received=received,
            lost=lost,
            other_system=self._n_other_system,
            bad_signature=self._n_bad_signature,
            malformed=self._n_malformed,
            mavlink1=self._n_mavlink1,
            unknown_type=self._n_unknown,
            sent=self._n_sent,
            setpoints_sent=self._n_setpoints,
            setpoints_rejected=self._n_rejected,
            commands_sent=self._n_commands,
        )
        return LinkStatus(
            name=self.name,
            target_system=self.target_system,
            connected=connected,
            heartbeat_age_s=hb_age,
            autopilot=autopilot_flavour(autopilot) if has_hb else "unknown",
            vehicle_type=vtype,
            armed=armed,
            mode=mode,
            offboard=offboard,
            landed=landed,
            landed_state=landed_state,
            system_status=sys_status,
            position_enu_m=pos,
            velocity_enu_mps=vel,
            position_age_s=age(lpn),
            rpy_rad=rpy,
            quaternion_wxyz=quat,
            body_rates_flu_radps=rates,
            attitude_age_s=age(src),
            battery_voltage_v=volt,
            battery_remaining=remaining,
            link_quality=quality if connected else 0.0,
            counters=counters,
        )

    def uav_status(self) -> UavStatus:
        """What the station consumes."""
        s = self.status()
        return UavStatus(connected=s.connected, armed=s.armed, offboard=s.offboard, landed=s.landed)
