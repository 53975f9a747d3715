"""``tandem check --config F [--json]``: the preflight of a lab, before ``tandem gcs``.

One line per item, pass or fail with its figure; exit 0 only when no item failed, i.e.
nothing the check can see would stop a run. It never arms, never changes a mode and
never moves anything: on Zenoh it only subscribes (as the read-only ``viewer`` user);
on MAVLink it sends only HEARTBEAT (as a GCS), PARAM_REQUEST_READ and TIMESYNC (its
links are passive: :class:`~gcs.adapters.links.mavlink.MavlinkLink` ``passive=True``
skips the ArduPilot setup, which would write GUID_OPTIONS, a permanent parameter, and
send the EKF origin).

Items (one function each, :data:`~gcs.processes.check_items.ITEMS` order; add one by
writing a function in :mod:`gcs.processes.check_items` that takes the
:class:`~gcs.processes.check_probe.Probe` and returns :class:`Item` s):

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

This module is the command: it runs the observation (:mod:`gcs.processes.check_probe`),
the items (:mod:`gcs.processes.check_items`) and prints them, as lines or as the
``tandem.check.v1`` JSON document.
"""

from __future__ import annotations

import json
import logging
import pathlib
import sys

# Observing and judging are modules of their own (check_probe, check_items); the names
# tests and callers use stay importable from here.
from gcs.processes.check_items import ITEMS, UAV_ITEMS, Item, check_uav_signing, rate_age_jitter
from gcs.processes.check_probe import MOCAP_WINDOW_S, Probe, observe

__all__ = ["ITEMS", "MOCAP_WINDOW_S", "SCHEMA", "UAV_ITEMS", "Item", "Probe", "check_uav_signing", "cmd_check",
           "document", "observe", "rate_age_jitter", "run_check"]

SCHEMA = "tandem.check.v1"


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
