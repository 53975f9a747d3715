"""The items of ``tandem check``: each a function of the observed :class:`Probe` that
returns pass/fail :class:`Item` s with their figures (rates, ages, failsafe parameters
in words, signing, clock offset), in :data:`ITEMS` order.

Apart from the observing (:mod:`gcs.processes.check_probe`): judging opens nothing and
waits for nothing, so the thresholds and the wording live here, readable on their own.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass

from gcs.processes.check_probe import MOCAP_WINDOW_S, TIMESYNC_REQUESTS, ZENOH_CONNECT_S, Probe, bodies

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


def check_zenoh(p: Probe) -> list[Item]:
    z = p.cfg.zenoh
    if p.zenoh_error:
        return [Item("zenoh", False, p.zenoh_error)]
    where = (f"listening on {', '.join(z.gcs_listen)} in the GCS's place" if p.zenoh_role == "hub"
             else f"{z.mode} of {', '.join(z.connect)}")
    alive = ", ".join(sorted(p.alive)) or "none"
    ok = p.zenoh_peers > 0
    return [Item("zenoh", ok, f"{where}; {p.zenoh_peers} node(s) connected; alive: {alive}"
                 + ("" if ok else f" (nothing connected within {ZENOH_CONNECT_S:g} s)"))]


def check_mocap(p: Probe) -> list[Item]:
    from gcs.adapters.schemas import MocapPose

    cfg = p.cfg
    lo, hi = cfg.safety.lab_min_m, cfg.safety.lab_max_m
    limit_ms = cfg.estimation.control_stale_s * 1e3
    min_rate = 0.5 * cfg.mocap.rate_hz
    items = []
    for body in bodies(cfg):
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


def ugv_polls_verdict(polls: list[tuple[bool, bool]]) -> tuple[bool, str]:
    """Judge the UGV link's (alive, state fresh) polls from the first poll that was both:
    a link still coming up when the window opened (its token or first state not in
    yet, seen under load) is not a flapping one. From there it must be alive and fresh
    at the end and fresh in 90 % of the polls, and those polls must be at least half
    of the window's (a link up only for its last moments proves nothing); a link never
    both fails."""
    start = next((i for i, (a, f) in enumerate(polls) if a and f), len(polls))
    judged = polls[start:] or polls
    n = len(judged)
    alive = sum(a for a, _ in judged)
    fresh = sum(f for _, f in judged)
    ok = start < len(polls) and 2 * n >= len(polls) and judged[-1] == (True, True) and fresh >= 0.9 * n
    seen = f"alive {alive}/{n}, state fresh {fresh}/{n} polls"
    if 0 < start < len(polls):
        seen += f" (after {start} while it came up)"
    return ok, seen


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
    # Alive and fresh at the end of the window, and for most of it (a flapping link fails).
    ok, polls_seen = ugv_polls_verdict(p.ugv_polls)
    seen = f"{cfg.ugv.link} link: {polls_seen}"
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
        return Item(name, False, f"no TIMESYNC answer to {TIMESYNC_REQUESTS} requests")
    offset_ms, rtt_ms = min(got, key=lambda s: s[1])  # the tightest round trip bounds the offset best
    return Item(name, True, f"TIMESYNC offset {offset_ms:+.3f} ms (vehicle minus this host), round trip "
                f"{rtt_ms:.2f} ms ({len(got)}/{TIMESYNC_REQUESTS} answered)")


UAV_ITEMS: tuple[Callable[[Probe, object], Item], ...] = (
    check_uav_heartbeat, check_uav_vision, check_uav_failsafe, check_uav_signing, check_uav_clock,
)
ITEMS: tuple[Callable[[Probe], list[Item]], ...] = (
    check_zenoh,
    check_mocap,
    check_ugv,
    lambda p: [item(p, f) for f in p.cfg.team.followers for item in UAV_ITEMS],
)
