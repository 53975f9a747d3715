"""What ``tandem check`` observes (:class:`Probe`), and how: the check's Zenoh session
(in the GCS's place or as a node), subscriptions that only record arrivals, the lab's
mocap bridge as a child for the check, read-only MAVLink links (heartbeat, parameters,
TIMESYNC), the station's own UGV link asked only for its status; all closed at the end.

Apart from the items (:mod:`gcs.processes.check_items`), which judge a finished
:class:`Probe` without any I/O: the observation is the one part with sockets, threads
and a clock, and an item can be tested on a hand-made Probe.
"""

from __future__ import annotations

import logging
import math
import os
import pathlib
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"

log = logging.getLogger("tandem.check")

MOCAP_WINDOW_S = 2.0
"""How long poses and UGV state reports are counted for their rate and jitter."""
ZENOH_CONNECT_S = 3.0
"""How long the Zenoh hub/router gets to show a connected node (vehicles retry every 0.5 s)."""
TIMESYNC_REQUESTS = 5
"""TIMESYNC requests sent to each UAV, 50 ms apart (its clock item keeps the tightest round trip)."""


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


def bodies(cfg) -> list[str]:
    """The mocap bodies the GCS will fuse: the UGV and every follower."""
    return [cfg.ugv.name, *(f.name for f in cfg.team.followers)]


_PX4_PARAMS = ("EKF2_EV_CTRL", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_FAIL_ACT_T", "COM_DL_LOSS_T", "NAV_DLL_ACT")
# SYSID_MYGCS is MAV_GCS_SYSID from ArduPilot 4.7: both are asked, one answers.
_ARDUPILOT_PARAMS = ("EK3_SRC1_POSXY", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "GUID_TIMEOUT", "SYSID_MYGCS", "MAV_GCS_SYSID")
_ROVER_PARAMS = ("FS_GCS_ENABLE", "FS_TIMEOUT", "FS_ACTION", "SYSID_MYGCS", "MAV_GCS_SYSID")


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
    for _ in range(TIMESYNC_REQUESTS):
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
            for body in bodies(cfg):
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
            while time.monotonic() - t0 < ZENOH_CONNECT_S and _connected(bus) == 0:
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

