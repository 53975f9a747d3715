"""`tandem run --no-viewer` end to end: real processes, real Zenoh and MAVLink on loopback."""

import contextlib
import json
import os
import pathlib
import signal
import time

import pytest
from helpers import cpu_latency_writable, fifo_allowed, finished_run, holds_cpu_latency, processes_mentioning, tandem

from gcs.config import load_config
from gcs.core.metrics import PAPER_BOUNDS
from vehicles_sim.inprocess import simulate

pytestmark = pytest.mark.timeout(300)


def _wait_gcs_up(p, out: pathlib.Path) -> None:
    """Until the run's GCS says it is up (its log), the run still going."""
    t0 = time.monotonic()
    while not (out / "logs" / "gcs.log").exists() or "gcs up" not in (out / "logs" / "gcs.log").read_text():
        assert time.monotonic() - t0 < 60 and p.poll() is None, p.communicate()
        time.sleep(0.1)


def test_run_completes_within_bounds_and_near_simulate(tmp_path, reaper):
    out = tmp_path / "run"
    p = tandem("run", "--no-viewer", "--out", str(out))
    reaper(p)
    stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is True and m["source"] == "truth" and m["failsafes"] == []
    for (group, key), bound in PAPER_BOUNDS.items():
        if key in ("roll_max_deg", "pitch_max_deg"):
            continue  # the issue bounds position, height and yaw for the real stack
        assert m[group][key] <= bound, f"{group}.{key} = {m[group][key]}"
    sim = simulate(load_config()).metrics
    # Within 2x of the in-process simulation; errors that small are near the noise
    # floor of one real-time run (scheduling on a shared 2-core machine), so an
    # absolute allowance stands beside the factor. A maximum is one sample: with the
    # suite on two workers a vehicle process starved for a moment by its neighbour
    # (the UAV's 0.25 s lag reset) gave y 23 mm once against 7 mm usually, so the
    # maxima get 20 mm and the RMS errors, which one moment does not move, keep 5 mm.
    # The yaw maximum gets 1 deg: 0.31 deg in quiet runs, 0.82 once in a loaded CI run
    # (57 late attitude ticks), 0.27 in simulation; a frame or sign error is degrees.
    # A stall of the UAV process over 0.25 s (it counts them: lag_resets, skipped, not
    # replayed; none in a normal run) can move its maxima further: then the UAV's
    # maxima answer to the paper's bounds above only; its RMS errors and all of the
    # UGV's still to the simulation. Likewise a stall of the GCS's own loop (its
    # metrics: a cycle that began over 50 ms after its trigger, jitter_us max; the p50
    # is ~0.08 ms): commands stop
    # for that long and every vehicle's maxima move (UGV longitudinal 41 mm against 12
    # in simulation once, after a 76 ms gap in a loaded CI run): then every maximum
    # answers to the paper's bounds only, and the RMS errors still to the simulation.
    stats = json.loads((out / "logs" / "uav1.log").read_text().split("uav uav1 stats ", 1)[1].splitlines()[0])
    stalled = stats["lag_resets"] > 0
    gcs_late_ms = m["gcs_loop"]["jitter_us"]["max"] / 1e3
    gcs_stalled = gcs_late_ms > 50.0
    if stalled or gcs_stalled:
        print(f"stalls: UAV process {stats['lag_resets']}, GCS cycle at most {gcs_late_ms:.0f} ms late: "
              "maxima held to the paper's bounds only")
    for group, key, floor in (("ugv", "lateral_max_m", 0.005), ("ugv", "longitudinal_max_m", 0.01),
                              ("ugv", "lateral_rms_m", 0.005), ("ugv", "longitudinal_rms_m", 0.005),
                              ("uav", "x_max_m", 0.02), ("uav", "y_max_m", 0.02), ("uav", "z_max_m", 0.01),
                              ("uav", "xy_rms_m", 0.005), ("uav", "yaw_max_deg", 1.0)):
        if "_max_" in key and (gcs_stalled or (stalled and group == "uav")):
            continue
        allowed = max(2.0 * sim[group][key], sim[group][key] + floor)
        assert m[group][key] <= allowed, f"{group}.{key}: run {m[group][key]:.4f} vs simulate {sim[group][key]:.4f}"
    assert "ugv.lateral_max_m" in stdout  # the table was printed
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    phases = [e["to"] for e in events if e["kind"] == "phase"]
    assert phases == ["arming", "takeoff", "hover", "join", "cooperative", "stop", "landing", "done"]
    assert (out / "report.png").stat().st_size > 20_000
    assert m["gcs_loop"]["cycles"] > 1000
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []


def _threads(pid: int) -> list[tuple[str, int, int]]:
    """(name, policy, priority) of each thread of a process (one that ends meanwhile is skipped)."""
    out = []
    for t in pathlib.Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (t / "comm").read_text().strip()
            out.append((name, os.sched_getscheduler(int(t.name)), os.sched_getparam(int(t.name)).sched_priority))
        except (OSError, ProcessLookupError):
            continue
    return out


@pytest.mark.skipif(not fifo_allowed(), reason="this user may not take SCHED_FIFO")
def test_every_process_of_a_run_and_its_zenoh_threads_take_the_realtime_policy(tmp_path, reaper):
    out = tmp_path / "rt"
    p = tandem("run", "--no-viewer", "--out", str(out))
    reaper(p)
    _wait_gcs_up(p, out)
    time.sleep(1.0)  # the launcher takes it once every child is up
    want = load_config().realtime.priority
    seen, latency = {}, {}
    for pid in processes_mentioning(str(out)):
        cmd = pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        role = next((r for r in ("vehicles_sim ugv", "vehicles_sim mocap", "vehicles_sim uav", "gcs.cli gcs",
                                 "gcs.cli run") if r in cmd), cmd)
        with contextlib.suppress(OSError):  # ProcessLookupError, FileNotFoundError: it ended meanwhile
            seen[role] = ((os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority), _threads(pid))
            latency[role] = holds_cpu_latency(pid)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=30)
    fifo = (os.SCHED_FIFO, want)
    for role in ("vehicles_sim ugv", "vehicles_sim mocap", "vehicles_sim uav", "gcs.cli gcs", "gcs.cli run"):
        main, threads = seen[role]
        assert main == fifo, (role, seen[role])  # the loop
        # Zenoh's receive, transmit and network threads (zenoh-runtime's names): the
        # GCS's woken by the mocap's poses, the launcher's routing the vehicles' truth.
        zenoh = [(n, pol, pr) for n, pol, pr in threads if n.split("-")[0] in ("rx", "tx", "net")]
        assert zenoh and all((pol, pr) == fifo for _, pol, pr in zenoh), (role, threads)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own process never
    start = next(json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()
                 if json.loads(line)["kind"] == "start")
    assert start["scheduling"] == f"SCHED_FIFO {want}"
    # [realtime] cpu_dma_latency_us: the GCS alone holds the host's request (one is
    # enough on a host; the kernel keeps the lowest), and says so in its start event.
    # An rtprio-only user (limits.conf, no udev rule) checks the refusal instead.
    if cpu_latency_writable():
        assert {r for r, held in latency.items() if held} == {"gcs.cli gcs"}, latency
        assert start["cpu_dma_latency"] == f"{load_config().realtime.cpu_dma_latency_us} us"
    else:
        assert not any(latency.values()) and start["cpu_dma_latency"] == "refused", latency
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []


def test_ctrl_c_and_a_dying_child_leave_no_process(tmp_path, reaper):
    out = tmp_path / "int"
    p = tandem("run", "--no-viewer", "--out", str(out))
    reaper(p)
    _wait_gcs_up(p, out)
    assert len(processes_mentioning(str(out))) >= 5  # launcher, ugv, mocap, uav, gcs
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=30)
    assert p.returncode != 0  # interrupted: not completed
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []

    out2 = tmp_path / "dies"
    p = tandem("run", "--no-viewer", "--out", str(out2))
    reaper(p)
    _wait_gcs_up(p, out2)
    ugv_pid = next(pid for pid in processes_mentioning(str(out2))
                   if b"vehicles_sim ugv" in pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" "))
    os.kill(ugv_pid, signal.SIGKILL)
    _, stderr = p.communicate(timeout=30)
    assert p.returncode == 1
    assert "ugv exited" in stderr
    time.sleep(0.5)
    assert processes_mentioning(str(out2)) == []


def test_run_in_position_mode_for_stock_autopilots(tmp_path, reaper):
    """SET_POSITION_TARGET_LOCAL_NED instead of attitude: the autopilot's own position
    loop flies the formation reference (how a stock PX4/ArduPilot is driven)."""
    from gcs.config import DEFAULT_CONFIG_PATH

    cfg_path = tmp_path / "position.toml"
    cfg_path.write_text(DEFAULT_CONFIG_PATH.read_text().replace('setpoint_mode = "attitude"', 'setpoint_mode = "position"'))
    out = tmp_path / "run"
    m = finished_run(reaper, out, "--config", str(cfg_path))
    assert m["completed"] is True
    for (group, key), bound in PAPER_BOUNDS.items():
        if group == "uav" and key in ("x_max_m", "y_max_m", "z_max_m", "yaw_max_deg"):
            assert m[group][key] <= bound, f"{group}.{key} = {m[group][key]}"
    line = next(x for x in (out / "logs" / "uav1.log").read_text().splitlines() if x.startswith("uav uav1 stats "))
    stats = json.loads(line.split(" ", 3)[3])
    # Position targets flew it; attitude targets (thrust 0) only idled the motors on the
    # ground: while arming and after touchdown.
    assert stats["position_targets"] > 1000
    assert stats["attitude_targets"] < stats["position_targets"] / 4


def test_run_with_the_timer_trigger_completes_on_fresh_poses(tmp_path, reaper):
    """rates.gcs_trigger = "timer": the GCS cycles on its own clock at gcs_hz, and its
    poses still carry their arrival on our clock. It once read them with arrival 0, so
    the estimator took every pose for one from the future and the mission never got off
    the ground."""
    from gcs.config import save_config

    cfg_path = save_config(load_config(overrides={"rates": {"gcs_trigger": "timer"}}), tmp_path / "timer.toml")
    out = tmp_path / "run"
    m = finished_run(reaper, out, "--config", str(cfg_path))
    assert m["completed"] is True and m["failsafes"] == []
    for name, est in m["counters"]["estimators"].items():
        assert est["rejected_future"] == 0 and est["accepted"] > 1000, (name, est)
    for (group, key), bound in PAPER_BOUNDS.items():
        if key not in ("roll_max_deg", "pitch_max_deg"):
            assert m[group][key] <= bound, f"{group}.{key} = {m[group][key]}"
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []
