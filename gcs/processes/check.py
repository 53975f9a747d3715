"""``tandem check --config F [--json]``: the preflight of a lab, before ``tandem gcs``.

One line per item, pass or fail with its figure; exit 0 only when no item failed, i.e.
nothing the check can see would stop a run. It never arms, never changes a mode and
never moves anything: on Zenoh it only subscribes (as the read-only ``viewer`` user);
on MAVLink it sends only HEARTBEAT (as a GCS), PARAM_REQUEST_READ and TIMESYNC (its
links are passive: :class:`~gcs.adapters.links.mavlink.MavlinkLink` ``passive=True``
skips the ArduPilot setup, which would write GUID_OPTIONS, a permanent parameter, and
send the EKF origin).

Items (one function each, :data:`ITEMS` order; add one by writing a function that takes
the :class:`Probe` and returns :class:`Item` s):

- ``zenoh``: the session opened and another Zenoh node is connected (which are alive).
- ``mocap <body>``: each body the GCS will fuse (the UGV and every follower) arrives:
  rate Hz, age ms, inter-arrival jitter ms (standard deviation), tracking valid, inside
  the lab volume; with ``[mocap.source] backend = "motioncapture"`` the lab's bridge
  (``tandem mocap-bridge``) is started as a child for the check and stopped after it.
- ``ugv <name>``: alive on its link and its state fresh, as the station's own UGV link
  (:func:`gcs.adapters.links.ugv.make_ugv_link`) judges them over the window, with
  figures: for ``link = "zenoh"`` the state reports' rate, age and jitter; for
  ``"mavlink"`` a read-only MAVLink link to the rover (its heartbeat and mode: the
  station's rover link would arm it, so it is not used here) and ArduPilot Rover's
  GCS failsafe: FS_GCS_ENABLE (0 fails: the car would not stop when the GCS is lost),
  FS_TIMEOUT, FS_ACTION (0 "Nothing" fails too) and SYSID_MYGCS (not the GCS's sysid
  fails: the rover would not count this GCS's heartbeat).
- per UAV: ``<uav> heartbeat`` (rate, age, flavour, sysid, mode, armed: a vehicle armed
  before the run fails), ``<uav> vision`` (the estimator's vision aiding parameter and a
  fresh local position estimate), ``<uav> failsafe`` (offboard/GCS loss timeouts and
  actions; an ArduPilot fails when SYSID_MYGCS is not the GCS's sysid, so that its GCS
  failsafe would never trigger, and with ``setpoint_mode = "attitude"`` when
  GUID_TIMEOUT is over 1 s, as long as ArduCopter flies a stale attitude target),
  ``<uav> signing`` (off fails unless the link is on loopback: unsigned MAVLink on a
  network lets anyone command the vehicle), ``<uav> clock`` (TIMESYNC offset and
  round trip).

Freshness is judged on this host's clock (arrival times), never by a sender's stamp.

Topology: with ``hub = "gcs"`` the GCS is the Zenoh hub the vehicles connect to, and it
is not running yet (this is its preflight), so the check stands in for it: it listens on
``gcs_listen`` as the GCS would (with the GCS's credentials, which check the others); if
that address is taken (a GCS is up) it joins as a node. With ``hub = "supervisor"`` or
``"router"`` it is a node (a client of the lab's router).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import pathlib
import shutil
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"

log = logging.getLogger("tandem.check")

SCHEMA = "tandem.check.v1"
MOCAP_WINDOW_S = 2.0
"""How long poses and UGV state reports are counted for their rate and jitter."""
_ZENOH_CONNECT_S = 3.0
"""How long the Zenoh hub/router gets to show a connected node (vehicles retry every 0.5 s)."""
_TIMESYNC_REQUESTS = 5

# PX4 COM_OBL_RC_ACT / NAV_DLL_ACT words; the ones that drop or strand a vehicle without
# RC sticks (a lab's offboard flight has none at hand) fail.
_PX4_OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold",
                    6: "Terminate", 7: "Disarm"}
_PX4_OBL_UNSAFE = {2, 6, 7}
_PX4_DLL_ACTIONS = {0: "Disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
# ArduCopter FS_GCS_ENABLE (ArduCopter/Parameters.cpp).
_ARDUCOPTER_FS_GCS = {0: "Disabled", 1: "RTL", 2: "Continue mission in Auto", 3: "SmartRTL or RTL",
                      4: "SmartRTL or Land", 5: "Land", 6: "DO_LAND_START or RTL", 7: "Brake or Land"}
# ArduPilot Rover FS_GCS_ENABLE and FS_ACTION (Rover/Parameters.cpp).
_ROVER_FS_GCS = {0: "Disabled", 1: "Enabled", 2: "Enabled, continue the mission in Auto"}
_ROVER_FS_ACTION = {0: "Nothing", 1: "RTL", 2: "Hold", 3: "SmartRTL or RTL", 4: "SmartRTL or Hold", 5: "Terminate",
                    6: "Loiter or Hold"}
GUID_TIMEOUT_MAX_S = 1.0
"""ArduCopter keeps flying the last attitude target for GUID_TIMEOUT; longer than this
is too long a stale target for a lab flight (setpoint_mode = "attitude")."""


@dataclass(frozen=True)
class Item:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'}  {self.name:<18} {self.detail}"


class _Arrivals:
    """A Zenoh callback that only records (arrival ns, payload, encoding): nothing of
    Zenoh is called from it; decoding happens afterwards, on the check's thread."""

    def __init__(self) -> None:
        self.samples: list[tuple[int, bytes, str]] = []
        self._lock = threading.Lock()
        self._open = True

    def __call__(self, sample) -> None:
        rx = time.monotonic_ns()
        with self._lock:
            if self._open:
                self.samples.append((rx, sample.payload.to_bytes(), str(sample.encoding)))

    def restart(self) -> None:
        """Forget what arrived so far (the window starts now)."""
        with self._lock:
            self.samples.clear()

    def freeze(self) -> None:
        """The window is over: later arrivals are not counted (ages are taken now)."""
        with self._lock:
            self._open = False

    def decoded(self, schema) -> tuple[list[tuple[int, object]], int]:
        """(arrival ns, message) of every sample that decodes, and how many did not."""
        from gcs.adapters import schemas

        with self._lock:
            got = list(self.samples)
        out, bad = [], 0
        for rx, payload, enc in got:
            try:
                if enc != schema.encoding():
                    raise ValueError(enc)
                out.append((rx, schemas.decode(payload, schema)))
            except Exception:  # noqa: BLE001 - a malformed sample is counted, never fatal
                bad += 1
        return out, bad


def rate_age_jitter(arrivals_ns: list[int], now_ns: int) -> tuple[float, float, float, float]:
    """(rate Hz, age of the newest ms, jitter ms = std of the inter-arrival intervals,
    largest gap ms) of arrival times on this host's clock."""
    if not arrivals_ns:
        return 0.0, math.inf, math.nan, math.inf
    age_ms = (now_ns - arrivals_ns[-1]) * 1e-6
    if len(arrivals_ns) < 2:
        return 0.0, age_ms, math.nan, math.inf
    gaps = [(b - a) * 1e-6 for a, b in itertools.pairwise(arrivals_ns)]
    span_s = (arrivals_ns[-1] - arrivals_ns[0]) * 1e-9
    rate = (len(arrivals_ns) - 1) / span_s if span_s > 0 else math.inf
    return rate, age_ms, statistics.pstdev(gaps), max(gaps)


@dataclass
class Probe:
    """Everything the check observed; the item functions only read it."""

    cfg: object
    zenoh_role: str = ""
    zenoh_error: str = ""
    zenoh_peers: int = 0
    alive: set[str] = field(default_factory=set)
    mocap: dict[str, _Arrivals] = field(default_factory=dict)
    mocap_error: str = ""
    """Why no pose can arrive (the bridge child exited or never published)."""
    ugv_state: _Arrivals = field(default_factory=_Arrivals)
    ugv_alive: bool = False
    ugv_polls: list[tuple[bool, bool]] = field(default_factory=list)
    """(alive, speed fresh) of the UGV link's status, polled through the window."""
    ugv_error: str = ""
    ugv_mavlink: object = None
    """``link = "mavlink"``: the read-only link to the rover."""
    window_end_ns: int = 0
    links: dict[str, object] = field(default_factory=dict)
    link_errors: dict[str, str] = field(default_factory=dict)
    params: dict[str, dict[str, float | None]] = field(default_factory=dict)
    timesync: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    """Per UAV: (offset ms, round trip ms) of each answered TIMESYNC."""


# --- items ------------------------------------------------------------------------------


def check_zenoh(p: Probe) -> list[Item]:
    z = p.cfg.zenoh
    if p.zenoh_error:
        return [Item("zenoh", False, p.zenoh_error)]
    where = (f"listening on {', '.join(z.gcs_listen)} in the GCS's place" if p.zenoh_role == "hub"
             else f"{z.mode} of {', '.join(z.connect)}")
    alive = ", ".join(sorted(p.alive)) or "none"
    ok = p.zenoh_peers > 0
    return [Item("zenoh", ok, f"{where}; {p.zenoh_peers} node(s) connected; alive: {alive}"
                 + ("" if ok else f" (nothing connected within {_ZENOH_CONNECT_S:g} s)"))]


def _bodies(cfg) -> list[str]:
    return [cfg.ugv.name, *(f.name for f in cfg.team.followers)]


def check_mocap(p: Probe) -> list[Item]:
    from gcs.adapters.schemas import MocapPose

    cfg = p.cfg
    lo, hi = cfg.safety.lab_min_m, cfg.safety.lab_max_m
    limit_ms = cfg.estimation.control_stale_s * 1e3
    min_rate = 0.5 * cfg.mocap.rate_hz
    items = []
    for body in _bodies(cfg):
        got, bad = p.mocap[body].decoded(MocapPose) if body in p.mocap else ([], 0)
        valid = [(rx, m) for rx, m in got if m.tracking_valid and m.body == body]
        rate, age, jitter, gap = rate_age_jitter([rx for rx, _ in valid], p.window_end_ns)
        name = f"mocap {body}"
        if not valid:
            why = (f"{len(got)} poses, none tracking-valid" if got else "no pose") + f" within {MOCAP_WINDOW_S:g} s"
            items.append(Item(name, False, (p.mocap_error or why) + (f" ({bad} malformed)" if bad else "")))
            continue
        pos = valid[-1][1].position_m
        inside = all(a <= x <= b for a, x, b in zip(lo, pos, hi))
        problems = []
        if rate < min_rate:
            problems.append(f"rate below {min_rate:g} Hz")
        if age > limit_ms or gap > limit_ms:
            problems.append(f"gap/age over control_stale_s {limit_ms:.0f} ms")
        if not inside:
            problems.append("outside the lab volume [safety]")
        if bad:
            problems.append(f"{bad} malformed")
        detail = (f"{rate:.1f} Hz, age {age:.1f} ms, jitter {jitter:.2f} ms, max gap {gap:.1f} ms, "
                  f"at ({pos[0]:.2f}, {pos[1]:.2f}, {pos[2]:.2f}) m")
        items.append(Item(name, not problems, detail + ("; " + "; ".join(problems) if problems else "")))
    return items


def check_ugv(p: Probe) -> list[Item]:
    from gcs.adapters.schemas import UgvState

    cfg = p.cfg
    name = f"ugv {cfg.ugv.name}"
    if p.ugv_error:
        return [Item(name, False, p.ugv_error)]
    if cfg.ugv.link == "mavlink":
        link = p.ugv_mavlink
        u = cfg.ugv.mavlink
        if link is None or not link.status().connected:
            return [Item(name, False, f"no heartbeat from sysid {u.sysid} at {u.url} within "
                                      f"{cfg.mavlink.heartbeat_timeout_s:g} s")]
        st = link.status()
        detail = (f"mavlink {st.autopilot}, sysid {u.sysid}, mode {st.mode}, "
                  f"{'ARMED before the run' if st.armed else 'disarmed'}, heartbeat age "
                  f"{st.heartbeat_age_s * 1e3:.0f} ms at {u.url}")
        if st.autopilot != "ardupilot":
            return [Item(name, not st.armed, detail + "; GCS failsafe not checked (an ArduPilot Rover's only)")]
        parts, problems = _rover_failsafe(p.params.get(name, {}), cfg.mavlink.gcs_sysid)
        return [Item(name, not st.armed and not problems, "; ".join([detail, *parts, *problems]))]
    n = len(p.ugv_polls)
    alive = sum(a for a, _ in p.ugv_polls)
    fresh = sum(f for _, f in p.ugv_polls)
    # Alive and fresh at the end of the window, and for most of it (a flapping link fails).
    ok = n > 0 and p.ugv_polls[-1] == (True, True) and fresh >= 0.9 * n
    seen = f"{cfg.ugv.link} link: alive {alive}/{n}, state fresh {fresh}/{n} polls"
    if cfg.ugv.link != "zenoh":
        return [Item(name, ok, seen)]
    got, bad = p.ugv_state.decoded(UgvState)
    if not got:
        return [Item(name, False, f"{seen}; no state report within {MOCAP_WINDOW_S:g} s"
                     + (f" ({bad} malformed)" if bad else ""))]
    rate, age, jitter, _ = rate_age_jitter([rx for rx, _ in got], p.window_end_ns)
    st = got[-1][1]
    detail = (f"{seen}; state {rate:.1f} Hz, age {age:.1f} ms, jitter {jitter:.2f} ms, mode {st.mode}, "
              f"speed {st.speed_mps:.2f} m/s")
    if st.faults:
        ok = False
        detail += f", faults {', '.join(st.faults)}"
    return [Item(name, ok, detail)]


def _rover_failsafe(params: dict, gcs_sysid: int) -> tuple[list[str], list[str]]:
    """(what ArduPilot Rover's GCS failsafe is, what is wrong with it) from its
    FS_GCS_ENABLE, FS_TIMEOUT, FS_ACTION and SYSID_MYGCS."""
    fs, fs_t, act = params.get("FS_GCS_ENABLE"), params.get("FS_TIMEOUT"), params.get("FS_ACTION")
    if fs is None:
        return [], ["FS_GCS_ENABLE unreadable"]
    parts = [f"GCS loss (FS_GCS_ENABLE {int(fs)}: {_ROVER_FS_GCS.get(int(fs), '?')})"
             + (f" after {fs_t:g} s (FS_TIMEOUT)" if fs_t is not None else ", FS_TIMEOUT unreadable")
             + (f" -> {_ROVER_FS_ACTION.get(int(act), '?')} (FS_ACTION {int(act)})" if act is not None
                else ", FS_ACTION unreadable")]
    problems = []
    if int(fs) == 0:
        problems.append("no GCS failsafe: a lost GCS leaves the car driving")
    elif act is not None and int(act) == 0:
        problems.append("FS_ACTION 0 (Nothing): a lost GCS leaves the car driving")
    problems += _mygcs_problem(params, gcs_sysid, parts)
    return parts, problems


def _mygcs_problem(params: dict, gcs_sysid: int, parts: list[str]) -> list[str]:
    """ArduPilot counts only SYSID_MYGCS's heartbeats for its GCS failsafe (MAV_GCS_SYSID
    from 4.7): another sysid there and the failsafe never sees this GCS (appends the
    figure to ``parts``)."""
    mygcs = params.get("SYSID_MYGCS")
    key = "SYSID_MYGCS"
    if mygcs is None and params.get("MAV_GCS_SYSID") is not None:
        mygcs, key = params["MAV_GCS_SYSID"], "MAV_GCS_SYSID"
    if mygcs is None:
        return ["SYSID_MYGCS unreadable"]
    parts.append(f"{key} {int(mygcs)}")
    if int(mygcs) != gcs_sysid:
        return [(f"{key} {int(mygcs)} is not the GCS's sysid {gcs_sysid} ([mavlink] gcs_sysid): the GCS failsafe "
                 "would not see this GCS")]
    return []


def _no_heartbeat(p: Probe, f) -> str:
    return p.link_errors.get(f.name) or f"no heartbeat from sysid {f.sysid} at {f.mavlink}"


def check_uav_heartbeat(p: Probe, f) -> Item:
    link = p.links.get(f.name)
    name = f"{f.name} heartbeat"
    if link is None or not link.status().connected:
        return Item(name, False, f"{_no_heartbeat(p, f)} within {p.cfg.mavlink.heartbeat_timeout_s:g} s")
    st = link.status()
    ok_flavour = st.autopilot in ("px4", "ardupilot")
    detail = (f"{st.autopilot}, sysid {f.sysid}, type {st.vehicle_type}, mode {st.mode}, "
              f"{'ARMED' if st.armed else 'disarmed'}, age {st.heartbeat_age_s * 1e3:.0f} ms at {f.mavlink}")
    problems = []
    if not ok_flavour:
        problems.append("not a PX4 or ArduPilot autopilot")
    if st.armed:
        problems.append("armed before the run")
    return Item(name, not problems, detail + ("; " + "; ".join(problems) if problems else ""))


def _param(p: Probe, f, key: str) -> float | None:
    return p.params.get(f.name, {}).get(key)


def _flavour(p: Probe, f) -> str | None:
    link = p.links.get(f.name)
    if link is None or not link.status().connected:
        return None
    return link.status().autopilot


def check_uav_vision(p: Probe, f) -> Item:
    name = f"{f.name} vision"
    flavour = _flavour(p, f)
    if flavour is None:
        return Item(name, False, f"not checked: {_no_heartbeat(p, f)}")
    link = p.links[f.name]
    pos_age_s = link.message_age_s("LOCAL_POSITION_NED")
    estimate = (f"local position {pos_age_s * 1e3:.0f} ms old" if math.isfinite(pos_age_s)
                else "no local position estimate")
    direct = p.cfg.mavlink.vision_path == "direct"
    if flavour == "px4":
        ev = _param(p, f, "EKF2_EV_CTRL")
        if ev is None:
            return Item(name, False, f"EKF2_EV_CTRL unreadable; {estimate}")
        fed = int(ev) & 0b11 == 0b11  # horizontal and vertical position from vision
        aiding = f"EKF2_EV_CTRL {int(ev)} ({'position from vision' if fed else 'vision position NOT used'})"
    else:
        src = _param(p, f, "EK3_SRC1_POSXY")
        if src is None:
            return Item(name, False, f"EK3_SRC1_POSXY unreadable; {estimate}")
        fed = int(src) == 6  # ExternalNav
        aiding = f"EK3_SRC1_POSXY {int(src)} ({'ExternalNav' if fed else 'not ExternalNav'})"
    # With vision_path = "direct" the mocap already feeds the estimator, so an estimate
    # must exist now; with "gcs" vision starts with the GCS, after this check.
    fresh = pos_age_s < 1.0
    ok = fed and (fresh or not direct)
    note = "" if direct else " (vision_path gcs: fed once the GCS runs)"
    return Item(name, ok, f"{aiding}; {estimate}{note}")


def check_uav_failsafe(p: Probe, f) -> Item:
    name = f"{f.name} failsafe"
    flavour = _flavour(p, f)
    if flavour is None:
        return Item(name, False, f"not checked: {_no_heartbeat(p, f)}")
    if flavour == "px4":
        loss_t, act = _param(p, f, "COM_OF_LOSS_T"), _param(p, f, "COM_OBL_RC_ACT")
        if loss_t is None or act is None:
            return Item(name, False, "COM_OF_LOSS_T / COM_OBL_RC_ACT unreadable")
        obl = _PX4_OBL_ACTIONS.get(int(act), act)
        parts = [f"offboard loss after {loss_t:g} s (COM_OF_LOSS_T) -> {obl} (COM_OBL_RC_ACT {int(act)})"]
        hold = _param(p, f, "COM_FAIL_ACT_T")
        if hold is not None:
            parts.append(f"hold {hold:g} s first (COM_FAIL_ACT_T)")
        dll_t, dll = _param(p, f, "COM_DL_LOSS_T"), _param(p, f, "NAV_DLL_ACT")
        if dll is not None:
            parts.append(f"GCS loss after {dll_t if dll_t is not None else '?'} s -> "
                         f"{_PX4_DLL_ACTIONS.get(int(dll), dll)} (NAV_DLL_ACT {int(dll)})")
        else:
            parts.append("GCS-loss parameters absent")
        ok = int(act) not in _PX4_OBL_UNSAFE
        if not ok:
            parts.append("that action needs RC sticks or drops the vehicle")
        return Item(name, ok, "; ".join(parts))
    fs, fs_t, guid_t = _param(p, f, "FS_GCS_ENABLE"), _param(p, f, "FS_GCS_TIMEOUT"), _param(p, f, "GUID_TIMEOUT")
    if fs is None:
        return Item(name, False, "FS_GCS_ENABLE unreadable")
    parts = ["GCS loss" + (f" after {fs_t:g} s (FS_GCS_TIMEOUT)" if fs_t is not None else "")
             + f" -> {_ARDUCOPTER_FS_GCS.get(int(fs), fs)} (FS_GCS_ENABLE {int(fs)})",
             f"guided setpoint timeout GUID_TIMEOUT {guid_t:g} s" if guid_t is not None else "GUID_TIMEOUT absent"]
    problems = []
    if int(fs) == 0:
        problems.append("no GCS failsafe: a lost GCS leaves the vehicle flying")
    if p.cfg.mavlink.setpoint_mode == "attitude":
        if guid_t is None:
            problems.append("GUID_TIMEOUT unreadable (setpoint_mode attitude)")
        elif guid_t > GUID_TIMEOUT_MAX_S:
            problems.append(f"GUID_TIMEOUT over {GUID_TIMEOUT_MAX_S:g} s: a lost GCS leaves ArduCopter flying "
                            "its last attitude target that long (setpoint_mode attitude)")
    problems += _mygcs_problem(p.params.get(f.name, {}), p.cfg.mavlink.gcs_sysid, parts)
    return Item(name, not problems, "; ".join(parts + problems))


def check_uav_signing(p: Probe, f) -> Item:
    name = f"{f.name} signing"
    link = p.links.get(f.name)
    signed = bool(p.cfg.mavlink.signing_key_hex or p.cfg.mavlink.signing_key_file)
    if link is None:
        return Item(name, False, f"{'on' if signed else 'off'}; not checked: {_no_heartbeat(p, f)}")
    c = link.counters()
    if signed:
        connected = link.status().connected
        rejected = c.bad_signature + c.replayed
        detail = f"on: {c.received} signed frames accepted, {rejected} rejected"
        if not connected:
            detail += " (no accepted heartbeat: the vehicle is unsigned or has another key)"
        return Item(name, connected, detail)
    if _on_loopback(f.mavlink):
        return Item(name, True, "off: MAVLink unsigned (on loopback: only this host can reach the link)")
    return Item(name, False, f"off on {f.mavlink}: anyone who reaches that link could command the vehicle "
                "(set [mavlink] signing_key_file, and the same key on the vehicle)")


def _on_loopback(url: str) -> bool:
    """A udp/udpin/tcp MAVLink URL on a loopback address (a serial link, a wildcard or
    any other address is a network a stranger may be on)."""
    import ipaddress

    from gcs.adapters.links.url import parse_mavlink_url

    try:
        u = parse_mavlink_url(url)
    except ValueError:
        return False
    if u.kind == "serial":
        return False
    if u.host == "localhost":
        return True
    try:
        return ipaddress.ip_address(u.host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_uav_clock(p: Probe, f) -> Item:
    name = f"{f.name} clock"
    if _flavour(p, f) is None:
        return Item(name, False, f"not checked: {_no_heartbeat(p, f)}")
    got = p.timesync.get(f.name, [])
    if not got:
        return Item(name, False, f"no TIMESYNC answer to {_TIMESYNC_REQUESTS} requests")
    offset_ms, rtt_ms = min(got, key=lambda s: s[1])  # the tightest round trip bounds the offset best
    return Item(name, True, f"TIMESYNC offset {offset_ms:+.3f} ms (vehicle minus this host), round trip "
                f"{rtt_ms:.2f} ms ({len(got)}/{_TIMESYNC_REQUESTS} answered)")


UAV_ITEMS: tuple[Callable[[Probe, object], Item], ...] = (
    check_uav_heartbeat, check_uav_vision, check_uav_failsafe, check_uav_signing, check_uav_clock,
)
ITEMS: tuple[Callable[[Probe], list[Item]], ...] = (
    check_zenoh,
    check_mocap,
    check_ugv,
    lambda p: [item(p, f) for f in p.cfg.team.followers for item in UAV_ITEMS],
)

_PX4_PARAMS = ("EKF2_EV_CTRL", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_FAIL_ACT_T", "COM_DL_LOSS_T", "NAV_DLL_ACT")
# SYSID_MYGCS is MAV_GCS_SYSID from ArduPilot 4.7: both are asked, one answers.
_ARDUPILOT_PARAMS = ("EK3_SRC1_POSXY", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "GUID_TIMEOUT", "SYSID_MYGCS", "MAV_GCS_SYSID")
_ROVER_PARAMS = ("FS_GCS_ENABLE", "FS_TIMEOUT", "FS_ACTION", "SYSID_MYGCS", "MAV_GCS_SYSID")


# --- observing --------------------------------------------------------------------------


def _open_bus(cfg, probe: Probe):
    """The check's Zenoh session (module docstring: in the GCS's place, or a node)."""
    import zenoh

    from gcs.adapters.bus import Bus, zenoh_settings

    dep = cfg.deployment.name
    if cfg.zenoh.hub == "gcs":
        try:
            bus = Bus(zenoh_settings(cfg, role="gcs"), deployment=dep, node="check").__enter__()
            probe.zenoh_role = "hub"
            return bus
        except (zenoh.ZError, RuntimeError) as exc:
            log.info("check: gcs_listen taken (%s): joining as a node", exc)
    try:
        bus = Bus(zenoh_settings(cfg, role="viewer"), deployment=dep, node="check").__enter__()
    except (zenoh.ZError, RuntimeError) as exc:  # RuntimeError: our own password file is missing
        probe.zenoh_error = f"cannot join {', '.join(cfg.zenoh.connect)}: {str(exc).split(' at ')[0]}"
        if cfg.zenoh.hub == "router" and cfg.zenoh.security.mode == "per_run":
            probe.zenoh_error += " (use the config `tandem router` wrote: it names the router's credentials)"
        return None
    probe.zenoh_role = "node"
    return bus


def _connected(bus) -> int:
    info = bus.session.info
    return len(list(info.routers_zid())) + len(list(info.peers_zid()))


def _start_bridge(cfg, config_path, probe: Probe, log_dir: pathlib.Path):
    """The lab's mocap bridge for the duration of the check, when the config asks for
    one (``[mocap.source] backend = "motioncapture"``); None otherwise."""
    from gcs.processes.launcher import Child

    if cfg.mocap.source.backend != "motioncapture":
        return None
    if config_path is None:
        probe.mocap_error = "mocap-bridge needs the config as a file (--config)"
        return None
    argv = [sys.executable, "-m", "gcs.cli", "mocap-bridge", "--config", str(config_path)]
    return Child("mocap-bridge", argv, log_path=log_dir / "mocap-bridge.log", ready_text="\0")


def _stop_bridge(child, probe: Probe) -> None:
    if child is None:
        return
    last = child.lines[-1] if child.lines else ""
    if not child.alive() and not probe.mocap_error:
        probe.mocap_error = f"mocap-bridge exited with {child.proc.returncode}" + (f": {last}" if last else "")
    elif not any(a.samples for a in probe.mocap.values()) and not probe.mocap_error:
        probe.mocap_error = ("mocap-bridge published nothing within connect_timeout_s + 1 s"
                             + (f" (it said: {last})" if last else ""))
    # Killed, not asked: it only reads the mocap, and its reader dies with it
    # (PR_SET_PDEATHSIG); a graceful stop would add half a second to every check.
    if child.alive():
        child.proc.kill()
    child.reap(5.0)


def _timesync(link, probe: Probe, name: str) -> None:
    """TIMESYNC requests, one every 50 ms, matched to their answers by ts1."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    answers = probe.timesync.setdefault(name, [])
    seen: set[int] = set()
    for _ in range(_TIMESYNC_REQUESTS):
        ts1 = time.monotonic_ns()
        # MavlinkLink has no public raw send and TIMESYNC is not a command (no ack); the
        # link's own sender keeps the signing and the one-lock rule.
        link._send(m2.MAVLink_timesync_message(0, ts1))
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            m = link.message("TIMESYNC")
            if m is not None and m.tc1 != 0 and m.ts1 == ts1 and ts1 not in seen:
                rx = time.monotonic_ns() - int(link.message_age_s("TIMESYNC") * 1e9)
                seen.add(ts1)
                answers.append(((m.tc1 - (ts1 + rx) / 2) * 1e-6, (rx - ts1) * 1e-6))
            time.sleep(0.001)


def observe(cfg, *, config_path: pathlib.Path | None = None) -> Probe:
    """Open everything, watch for the window, read what is asked, close everything."""
    from gcs.adapters.links.mavlink import MavlinkLink
    from gcs.adapters.links.mavlink.signing import signing_key_from_config
    from gcs.adapters.schemas import Keys

    probe = Probe(cfg)
    keys = Keys(cfg.deployment.name)
    log_dir = pathlib.Path(tempfile.mkdtemp(prefix="tandem-check-"))
    bridge = _start_bridge(cfg, config_path, probe, log_dir)
    bridge_t0 = time.monotonic()
    bus = _open_bus(cfg, probe)
    links: dict[str, MavlinkLink] = {}
    subs = []
    try:
        if bus is not None:
            for body in _bodies(cfg):
                probe.mocap[body] = _Arrivals()
                subs.append(bus.session.declare_subscriber(keys.mocap_pose(body), probe.mocap[body]))
            subs.append(bus.session.declare_subscriber(keys.ugv_state(cfg.ugv.name), probe.ugv_state))
            alive = bus.watch_alive()
        ugv = _open_ugv(cfg, bus, probe, links)
        for f in cfg.team.followers:
            try:
                links[f.name] = MavlinkLink.from_config(f, cfg.mavlink, passive=True).open()
            except (OSError, ValueError) as exc:
                probe.link_errors[f.name] = f"cannot open {f.mavlink}: {exc}"
        probe.links = dict(links)
        if cfg.ugv.link == "mavlink":
            u = cfg.ugv.mavlink
            try:
                links[f"ugv {cfg.ugv.name}"] = MavlinkLink.for_vehicle(
                    u.url, sysid=u.sysid, name=cfg.ugv.name, mavlink_cfg=cfg.mavlink,
                    signing_key=signing_key_from_config(cfg.mavlink), passive=True).open()
            except (OSError, ValueError) as exc:
                probe.ugv_error = f"cannot open {u.url}: {exc}"
        t0 = time.monotonic()
        if bus is not None:
            while time.monotonic() - t0 < _ZENOH_CONNECT_S and _connected(bus) == 0:
                time.sleep(0.02)
            # The window starts when the network is up (a hub waits for its nodes);
            # drop what arrived while nodes were still connecting.
            for a in (*probe.mocap.values(), probe.ugv_state):
                a.restart()
        window_end = time.monotonic() + MOCAP_WINDOW_S
        hb_end = t0 + cfg.mavlink.heartbeat_timeout_s
        # A bridge gets connect_timeout_s + 1 s from its start to deliver a first pose.
        bridge_deadline = bridge_t0 + cfg.mocap.source.connect_timeout_s + 1.0
        if bridge is not None:
            window_end = max(window_end, bridge_deadline)
        asked: set[str] = set()
        while True:
            for n, lk in links.items():
                if n not in asked and lk.status().connected:
                    asked.add(n)
                    if n in probe.links:  # a UAV
                        _read_params(lk, probe, n)
                        _timesync(lk, probe, n)
                    else:  # the MAVLink rover: its GCS failsafe
                        _read_params(lk, probe, n, names=_ROVER_PARAMS)
            if ugv is not None:
                st = ugv.ugv_status(time.monotonic_ns())
                probe.ugv_polls.append((st.alive, math.isfinite(st.speed_mps)))
            now = time.monotonic()
            if bridge is not None and now < window_end and (
                    not bridge.alive() or (now >= bridge_deadline and not any(a.samples for a in probe.mocap.values()))):
                window_end = now  # it died, or never delivered: nothing more will come
            if bus is not None:
                probe.zenoh_peers = max(probe.zenoh_peers, _connected(bus))
            waiting = [n for n in links if n not in asked]
            if now >= window_end and (not waiting or now >= hb_end):
                break
            time.sleep(0.02)
        for a in (*probe.mocap.values(), probe.ugv_state):
            a.freeze()
        probe.window_end_ns = time.monotonic_ns()
        probe.ugv_mavlink = links.get(f"ugv {cfg.ugv.name}")
        if bus is not None:
            probe.alive = set(alive.poll()) - {"check"}
            probe.ugv_alive = cfg.ugv.name in probe.alive
        return probe
    finally:
        _stop_bridge(bridge, probe)
        shutil.rmtree(log_dir, ignore_errors=True)
        for s in subs:
            try:
                s.undeclare()
            except Exception:  # closing the session undeclares it anyway
                log.debug("undeclare failed", exc_info=True)
        if bus is not None:
            bus.close()
        # The links' counters and status stay readable after close (the items read them).
        for lk in links.values():
            lk.close()


def _open_ugv(cfg, bus, probe: Probe, links: dict):
    """The station's own UGV link (zenoh, ros2), only ever asked for its status; None for
    a MAVLink rover (read through a plain link: the station's would arm it)."""
    from gcs.adapters.links.ugv import make_ugv_link

    if cfg.ugv.link == "mavlink" or bus is None:
        return None
    try:
        return make_ugv_link(cfg, bus)  # closed with the bus
    except Exception as exc:  # noqa: BLE001 - a link that cannot open is this item's failure
        probe.ugv_error = f"{cfg.ugv.link} link: cannot open: {exc}"
        return None


def _read_params(link, probe: Probe, name: str, names: tuple[str, ...] | None = None) -> None:
    flavour = link.status().autopilot
    if names is None:
        names = _PX4_PARAMS if flavour == "px4" else _ARDUPILOT_PARAMS if flavour == "ardupilot" else ()
    elif flavour != "ardupilot":
        names = ()  # Rover's names; another autopilot's failsafe is not known here
    handles = {pn: link.get_param(pn) for pn in names}
    end = time.monotonic() + link.command_timeout_s * (link.command_retries + 1) + 0.5
    for h in handles.values():
        h.wait(max(0.0, end - time.monotonic()))
    probe.params[name] = {pn: (float(h.value) if h.ok and h.value is not None else None) for pn, h in handles.items()}


def run_check(cfg, *, config_path: pathlib.Path | None = None) -> list[Item]:
    probe = observe(cfg, config_path=config_path)
    return [it for fn in ITEMS for it in fn(probe)]


def document(items: list[Item]) -> dict:
    return {"schema": SCHEMA, "ok": all(i.ok for i in items),
            "items": [{"name": i.name, "ok": i.ok, "detail": i.detail} for i in items]}


def cmd_check(args) -> int:
    from gcs.config import load_config

    cfg = load_config(args.config)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    items = run_check(cfg, config_path=args.config)
    doc = document(items)
    if args.json:
        print(json.dumps(doc))
    else:
        for it in items:
            print(it.line(), flush=True)
        failed = [i.name for i in items if not i.ok]
        print("check: all pass" if not failed else f"check: {len(failed)} failed: {', '.join(failed)}")
    return 0 if doc["ok"] else 1
