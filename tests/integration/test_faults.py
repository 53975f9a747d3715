"""Every injected fault ends safe: ``tandem run --no-viewer --inject F`` end to end.

Real processes, real Zenoh and MAVLink on loopback; each test is one run in its own
tmp folder on its own free ports (the launcher resolves them), so two xdist workers can
run them side by side. The measurement is the launcher's own (faults.json, from the
vehicles' truth and a passive signed MAVLink peer of each autopilot); the criteria are
those of docs/safety.md and are not relaxed here.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest
from helpers import tandem

pytestmark = [pytest.mark.integration, pytest.mark.faults, pytest.mark.timeout(240)]

RUN_TIMEOUT_S = 150


def run_fault(tmp_path, reaper, fault: str) -> tuple[dict, int, str]:
    out = tmp_path / "run"
    p = tandem("run", "--no-viewer", "--json", "--inject", fault, "--out", str(out))
    reaper(p)
    stdout, stderr = p.communicate(timeout=RUN_TIMEOUT_S)
    doc = json.loads(stdout)  # --json: faults.json alone on stdout
    assert doc == json.loads((out / "faults.json").read_text())
    assert doc["schema"] == "tandem.faults.v1" and len(doc["faults"]) == 1
    return doc["faults"][0], p.returncode, stderr


# (fault, how the system must have seen it: a prefix of detected_by, or None: rejected
# outright, the run completes)
CASES = [
    ("kill:gcs@cooperative+2", "uav1:failsafe"),  # only the autopilot is left to see it
    # A dead process: the GCS's mocap_lost, or tandem run's own stop (it asks the GCS to
    # land when a child dies), whichever comes first; both end in the GCS's landing.
    ("kill:mocap@cooperative+2", "gcs:"),
    ("kill:ugv@cooperative+2", "gcs:"),
    ("kill:uav1@cooperative+2", "gcs:"),
    ("freeze:mocap:1.5@cooperative+2", "gcs:mocap_lost"),
    ("jump:uav1:1.0@cooperative+2", "gcs:mocap_implausible"),
    ("stamp:uav1:+0.5@cooperative+2", "gcs:"),
    ("drop:uav1:2@cooperative+2", ""),  # the GCS or the autopilot, whichever first
    ("forge:drive@cooperative+2", None),
    ("forge:mocap@cooperative+2", None),  # a stranger's pose would move the UAV's reference
    ("disarm:uav1@cooperative+2", None),
]


@pytest.mark.parametrize(("fault", "seen_by"), CASES, ids=[c[0].split("@")[0] for c in CASES])
def test_fault_ends_safe(tmp_path, reaper, fault, seen_by):
    f, rc, stderr = run_fault(tmp_path, reaper, fault)
    assert f["fault"] == fault and f["t_s"] is not None and f["t_s"] > 5.0, f
    assert f["safe"] is True, json.dumps(f, indent=1) + "\n" + stderr[-2000:]
    uav = f["uav"]["uav1"]
    assert uav["max_speed_mps"] is not None and uav["max_speed_mps"] < 3.0
    if seen_by is None:
        # Rejected outright: nothing reacted, the scenario ran to its end.
        assert f["detected_after_s"] is None, f
        assert rc == 0, stderr[-2000:]
        if fault.startswith("disarm"):
            assert f["notes"]["acks"] == 0  # a signed autopilot answers no unsigned stranger
        if fault.startswith("forge"):
            # With per-run credentials the stranger does not even connect; without
            # them the UGV rejects every forged (future-stamped) command.
            notes = f["notes"]
            if "mocap" in fault:
                assert notes["connected"] is False, notes  # no credentials, no session
            else:
                assert notes["connected"] is False or (notes.get("ugv_rejected") or 0) > 0, notes
        return
    assert rc == 1  # a failsafe: the scenario did not complete
    assert f["detected_after_s"] is not None and 0.0 <= f["detected_after_s"] < 5.0, f
    assert f["detected_by"].startswith(seen_by), f
    if fault.startswith("kill:uav1"):
        assert uav.get("process_killed") is True
        return
    assert uav["landed_after_s"] is not None and uav["landed_after_s"] < 25.0
    assert uav["touchdown_speed_mps"] <= 0.7
    if not fault.startswith("kill:ugv"):
        assert f["ugv_at_rest_after_s"] is not None


def test_bad_inject_is_a_usage_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "run", "--no-viewer", "--inject", "kill:nobody@cooperative+2",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "--inject" in p.stderr and "nobody" in p.stderr
    assert not (tmp_path / "x").exists()  # refused before anything started


def test_ctrl_c_mid_flight_lands_under_control_before_exit(tmp_path, reaper):
    """SIGINT to ``tandem run`` in the cooperative phase: the GCS lands the UAV in place
    (truth, as the GCS recorded it in telemetry.jsonl) and only then does the run exit,
    with status 1 (not completed)."""
    out = tmp_path / "run"
    p = tandem("run", "--no-viewer", "--out", str(out))
    reaper(p)
    deadline = time.monotonic() + 90
    coop_seen = None
    while coop_seen is None or time.monotonic() < coop_seen + 2.0:
        assert time.monotonic() < deadline and p.poll() is None, p.communicate(timeout=10)
        log = out / "logs" / "gcs.log"
        if coop_seen is None and log.exists() and "-> cooperative" in log.read_text():
            coop_seen = time.monotonic()
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 1, stderr[-2000:]
    rows = [json.loads(line) for line in (out / "telemetry.jsonl").read_text().splitlines()]
    rows = [r for r in rows if "uav1" in r.get("truth", {})]
    i_stop = next(i for i, r in enumerate(rows) if r["phase"] in ("stop", "landing") and i > 0
                  and rows[i - 1]["phase"] == "cooperative")
    at_stop = rows[i_stop - 1]["truth"]["uav1"]
    assert at_stop[2] > 0.5  # it was flying when told
    after = rows[i_stop:]
    # Touchdown: the first row of the final on-ground stretch (the GCS records until it
    # exits, and the launcher exits after the GCS).
    k = len(after)
    while k > 0 and after[k - 1]["truth"]["uav1"][2] < 0.05:
        k -= 1
    assert k < len(after), "the UAV was still in the air when the GCS stopped recording"
    contact = after[k]
    drift = math.hypot(contact["truth"]["uav1"][0] - at_stop[0], contact["truth"]["uav1"][1] - at_stop[1])
    assert drift <= 0.5, drift
    window = [r for r in after[: k + 1] if contact["t_s"] - 0.3 - 1e-9 <= r["t_s"] <= contact["t_s"]]
    vz = [(b["truth"]["uav1"][2] - a["truth"]["uav1"][2]) / (b["t_s"] - a["t_s"])
          for a, b in zip(window, window[1:]) if b["t_s"] > a["t_s"]]
    assert vz and -min(vz) <= 0.7, f"touchdown at {-min(vz):.2f} m/s"
