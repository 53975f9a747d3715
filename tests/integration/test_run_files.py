"""The run folder as the field's tools read it, from a real `tandem run --no-viewer`:
run.mcap through the `mcap` reader (Foxglove's), uav1.tlog through pymavlink's tlog
reader (what MAVExplorer uses), complete runs and runs whose GCS was SIGKILLed."""

import json
import os
import pathlib
import signal
import time
from collections import Counter

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil

import pytest  # noqa: E402
from helpers import processes_mentioning, tandem  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs.config import load_config  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

MCAP_MAGIC = b"\x89MCAP0\r\n"


def read_mcap(path: pathlib.Path):
    """(topic counts, {topic: (schema name, schema encoding, message encoding)}, decoded by topic)."""
    counts, kinds, msgs = Counter(), {}, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] += 1
            kinds[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            msgs.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return counts, kinds, msgs


def read_tlog(path: pathlib.Path):
    """Every frame pymavlink's tlog reader finds: (type, source system, tlog stamp s)."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        if m.get_type() != "BAD_DATA":
            out.append((m.get_type(), m.get_srcSystem(), m._timestamp))


def telemetry_rows(path: pathlib.Path) -> list[dict]:
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # the line a kill cut short
            pass
    return rows


def test_complete_run_mcap_and_tlog(tmp_path, reaper):
    out = tmp_path / "run"
    t_start = time.time()
    p = tandem("run", "--no-viewer", "--out", str(out))
    reaper(p)
    stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    cfg = load_config(out / "config.toml")
    ugv, uav = cfg.ugv.name, cfg.team.followers[0].name

    data = (out / "run.mcap").read_bytes()
    assert data.startswith(MCAP_MAGIC) and data.endswith(MCAP_MAGIC)
    with open(out / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()  # closed: the summary Foxglove seeks with
    assert summary is not None and summary.statistics.message_count > 10_000
    counts, kinds, msgs = read_mcap(out / "run.mcap")
    rows = telemetry_rows(out / "telemetry.jsonl")
    # One /drive per GCS cycle, as telemetry.jsonl has one row per cycle.
    assert counts["/drive"] == len(rows) > 1000
    for body in (ugv, uav):
        assert counts[f"/estimate/{body}"] == sum(body in r["est"] for r in rows)
        assert counts[f"/truth/{body}"] == sum(body in r["truth"] for r in rows)
        assert counts[f"/mocap/{body}"] > 0.8 * len(rows)
    assert counts[f"/setpoint/{uav}"] == sum(uav in r["setpoint"] for r in rows)
    assert counts[f"/reference/{uav}"] == sum(uav in r["ref"] for r in rows)
    assert counts["/tf"] == len(rows)
    assert counts["/path"] == 1 and counts["/scene"] > 10
    phases = [m["phase"] for _, m in msgs["/phase"]]
    assert phases[-1] == "done" and "cooperative" in phases
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    # The mission's events; the node's own (start, stopped, viewer, operator) are not the driver's.
    assert counts["/events"] == sum(e["kind"] not in ("start", "stopped", "viewer", "operator") for e in events) > 0
    for topic, (schema, enc, msg_enc) in kinds.items():
        assert (enc, msg_enc) == ("jsonschema", "json"), topic
    assert kinds["/tf"][0] == "foxglove.FrameTransforms"
    assert kinds["/scene"][0] == kinds["/path"][0] == "foxglove.SceneUpdate"
    assert kinds[f"/mocap/{uav}"][0] == "foxglove.PoseInFrame"
    # Log time is the cycle's time, in order; /drive carries what telemetry.jsonl says.
    drive_t = [t for t, _ in msgs["/drive"]]
    assert drive_t == sorted(drive_t)
    assert all(abs(t / 1e9 - r["t_s"]) < 1e-3 for t, r in zip(drive_t, rows))
    mid = len(rows) // 2
    assert msgs["/drive"][mid][1]["speed_mps"] == pytest.approx(rows[mid]["drive"][0], abs=1e-4)
    tf = msgs["/tf"][mid][1]["transforms"]
    assert {t["child_frame_id"] for t in tf} >= {ugv, uav, f"{uav}_truth"}
    path_pts = msgs["/path"][0][1]["entities"][0]["lines"][0]["points"]
    assert len(path_pts) > 50

    frames = read_tlog(out / f"{uav}.tlog")
    kinds_by_src = Counter((k, src) for k, src, _ in frames)
    sent_sp = kinds_by_src[("SET_ATTITUDE_TARGET", cfg.mavlink.gcs_sysid)]
    assert sent_sp >= 0.9 * counts[f"/setpoint/{uav}"]  # each setpoint sent is in the tlog
    assert kinds_by_src[("HEARTBEAT", cfg.team.followers[0].sysid)] > 5  # received
    assert kinds_by_src[("HEARTBEAT", cfg.mavlink.gcs_sysid)] > 5  # sent
    stamps = [ts for _, _, ts in frames]
    assert t_start - 1 <= stamps[0] <= stamps[-1] <= time.time() + 1  # UNIX time, as QGC writes it
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []


def test_sigkill_of_the_gcs_leaves_readable_files(tmp_path, reaper):
    out = tmp_path / "run"
    p = tandem("run", "--no-viewer", "--out", str(out))
    reaper(p)
    t0 = time.monotonic()
    events = out / "events.jsonl"
    # Kill in the cooperative phase, after a few seconds of it.
    while not (events.exists() and '"to":"cooperative"' in events.read_text()):
        assert time.monotonic() - t0 < 120 and p.poll() is None, p.communicate()
        time.sleep(0.1)
    time.sleep(3.0)
    gcs_pid = next(pid for pid in processes_mentioning(str(out))
                   if b"gcs.cli gcs" in pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" "))
    os.kill(gcs_pid, signal.SIGKILL)
    killed_at = time.time()
    p.communicate(timeout=60)
    assert p.returncode != 0
    cfg = load_config(out / "config.toml")
    uav = cfg.team.followers[0].name

    # Cut at the last flush: closed by its provisional footer, with no summary (the
    # writer's finish never ran), so the reader reads the data section linearly.
    with open(out / "run.mcap", "rb") as f:
        assert make_reader(f).get_summary() is None
    counts, kinds, msgs = read_mcap(out / "run.mcap")  # make_reader(...).iter_messages(): no error
    rows = telemetry_rows(out / "telemetry.jsonl")
    assert "cooperative" in [m["phase"] for _, m in msgs["/phase"]]
    # Both logs lose at most about half a second (50 cycles at 100 Hz) to the kill.
    assert counts["/drive"] > 1000
    assert abs(counts["/drive"] - len(rows)) <= 120, (counts["/drive"], len(rows))
    assert counts[f"/setpoint/{uav}"] > 500 and counts["/tf"] == counts["/drive"]

    frames = read_tlog(out / f"{uav}.tlog")
    types = Counter(k for k, _, _ in frames)
    assert types["SET_ATTITUDE_TARGET"] > 500 and types["HEARTBEAT"] > 5
    assert killed_at - frames[-1][2] < 2.0  # the tlog runs up to the kill
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []
