"""tandem bench's stage split of the mocap -> setpoint path (bench_stack.stages_ms):
each frame's time cut at the GCS's trace points, once per frame, only for cycles that
sent a setpoint, matched to the UAV's receipt by the setpoint's MAVLink seq."""

from gcs.processes.bench_stack import latencies_ms, stages_ms

MS = 1_000_000


def _trace():
    return {
        "mocap": [["pub", 1, 100 * MS], ["pub", 2, 110 * MS], ["pub", 3, 120 * MS]],
        # frame, drive seq, t after the cycle, the UAV setpoint's seq
        "gcs": [
            ["cycle", 1, 1, 102 * MS, 7], ["stage", 1, 101 * MS, 101 * MS + MS // 10, 101 * MS + MS // 2],
            ["cycle", 1, 2, 103 * MS, 8], ["stage", 1, 102 * MS, 102 * MS + MS // 10, 102 * MS + MS // 2],
            ["cycle", 2, 3, 112 * MS, 8], ["stage", 2, 111 * MS, 111 * MS + MS // 10, 0],  # no setpoint sent
            ["cycle", -1, 4, 113 * MS, 8], ["stage", -1, 0, 113 * MS, 0],  # a watchdog cycle
        ],
        "uav1": [["sp", 7, 101 * MS + 800_000], ["sp", 8, 102 * MS + 900_000]],
        "ugv1": [["drive", 1, 101 * MS + 700_000]],
    }


def test_stages_split_the_latency_once_per_frame():
    st = stages_ms(_trace(), uav="uav1")
    assert {k: len(v) for k, v in st.items()} == {"zenoh": 1, "wake": 1, "cycle": 1, "mavlink": 1}
    assert st["zenoh"][0] == 1.0 and st["wake"][0] == 0.1 and st["cycle"][0] == 0.4
    assert abs(st["mavlink"][0] - 0.3) < 1e-12
    total = latencies_ms(_trace(), ugv="ugv1", uavs=["uav1"])["uav1"][0]
    assert abs(sum(v[0] for v in st.values()) - total) < 1e-12  # the stages add up to the figure


def test_a_setpoint_the_uav_never_received_counts_in_no_stage():
    tr = _trace()
    tr["uav1"] = [["sp", 9, 101 * MS + 800_000]]
    assert all(not v for v in stages_ms(tr, uav="uav1").values())


def test_a_setpoint_received_long_before_the_cycle_ended_still_counts():
    """The GCS preempted after sending: the UAV read the setpoint 2 ms before the
    cycle's closing stamp. It counts once, in the figure and in the stages."""
    tr = _trace()
    tr["gcs"][0] = ["cycle", 1, 1, 104 * MS, 7]
    lat = latencies_ms(tr, ugv="ugv1", uavs=["uav1"])["uav1"]
    assert len(lat) == 1 and abs(lat[0] - 1.8) < 1e-12
    st = stages_ms(tr, uav="uav1")
    assert len(st["mavlink"]) == 1 and abs(st["mavlink"][0] - 0.3) < 1e-12


def _doc(p99_on: float, p99_off: float) -> dict:
    from gcs.processes.bench_stack import _ratio

    loop = {"no_viewer": {"p50": 400.0, "p99": p99_on}, "no_viewer_mcap_off": {"p50": 400.0, "p99": p99_off},
            "viewer": {"p50": float("nan"), "p99": float("nan")}, "mcap_p99_ratio": _ratio(p99_on, p99_off)}
    return {"machine": "m", "gcs_cycle_us": {"p50": 50.0, "p99": 150.0},
            "mocap_to_setpoint_ms": {"p50": 0.6, "p99": 2.0}, "simulate_realtime_factor": 60.0,
            "lmi_synthesis_s": {"cold": 0.2, "warm": 0.1}, "stack_cpu_percent": {"no_viewer": 40.0, "viewer": 50.0},
            "gcs_loop_us": loop, "scale": []}


def test_the_report_judges_what_run_mcap_costs_the_loop_p99():
    from gcs.processes.bench import format_report

    line = next(x for x in format_report(_doc(1050.0, 1000.0)).splitlines() if "mcap_p99_ratio" in x)
    assert "1.050" in line and line.endswith("ok")
    line = next(x for x in format_report(_doc(1200.0, 1000.0)).splitlines() if "mcap_p99_ratio" in x)
    assert "1.200" in line and line.endswith("MISSED")
    # No run without run.mcap (a figure missing): no verdict rather than a wrong one.
    assert "mcap_p99_ratio" not in format_report(_doc(1200.0, float("nan")))


def test_the_report_prints_the_floor_and_the_stack_over_it():
    from gcs.processes.bench import format_report

    doc = _doc(1000.0, 1000.0)
    doc["mocap_to_setpoint_ms"].update(floor={"p50": 0.4, "p99": 1.0, "samples": 1080},
                                       over_floor_p50=1.5, over_floor_p99=2.0)
    line = next(x for x in format_report(doc).splitlines() if "floor" in x)
    assert "0.400" in line and "1.50x p50" in line and "2.00x p99" in line


def test_the_stacks_scheduling_is_read_from_the_kernel_and_printed():
    import subprocess
    import sys

    from helpers import fifo_allowed

    from gcs.processes.bench import format_report
    from gcs.processes.bench_stack import thread_scheduling

    want = fifo_allowed()
    code = ("import os, sys, time\n"
            + ("os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(3))\n" if want else "")
            + "print('up', flush=True)\nsys.stdin.read()\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "up"
        got = thread_scheduling([p.pid, 2 ** 22 + 12345])  # a pid that is not there counts nothing
    finally:
        p.stdin.close()
        p.wait(10)
        p.stdout.close()
    main = "SCHED_FIFO 3" if want else "SCHED_OTHER"
    assert got.get(main, 0) >= 1, got
    assert sum(got.values()) >= 1 and all(k.startswith("SCHED_") for k in got)
    doc = _doc(1000.0, 1000.0)
    doc["stack_scheduling"] = {"SCHED_FIFO 20": 40, "SCHED_OTHER": 9}
    line = next(x for x in format_report(doc).splitlines() if "by policy" in x)
    assert "SCHED_FIFO 20: 40" in line and "SCHED_OTHER: 9" in line


def test_the_host_cpu_latency_limit_is_read_from_the_kernel_and_reported():
    import pytest
    from helpers import cpu_latency_writable, other_cpu_latency_holders

    from gcs.processes.bench import format_report
    from gcs.processes.runtime import CPU_DMA_LATENCY, CpuLatency, cpu_latency_limit_us

    doc = _doc(1000.0, 1000.0)
    doc["host_cpu_latency_us"] = 0
    line = next(x for x in format_report(doc).splitlines() if "CPU latency limit" in x)
    assert line.split()[4:6] == ["0", "us"]
    doc["host_cpu_latency_us"] = 2_000_000_000
    line = next(x for x in format_report(doc).splitlines() if "CPU latency limit" in x)
    assert "no request" in line and "2000000000" not in line
    doc["host_cpu_latency_us"] = None  # unreadable: no line rather than a wrong one
    assert not any("CPU latency limit" in x for x in format_report(doc).splitlines())
    if not (CPU_DMA_LATENCY.exists() and cpu_latency_writable()):
        pytest.skip("this user may not read or write /dev/cpu_dma_latency")
    held = CpuLatency(11, prog="t")
    assert held.hold() == "11 us"
    try:
        before = other_cpu_latency_holders()
        during = [cpu_latency_limit_us() for _ in range(3)]  # each read opens the file too
        others = before + other_cpu_latency_holders()
    finally:
        held.release()
    assert all(v is not None and v <= 11 for v in during)  # the kernel keeps the lowest
    if not others:
        assert during == [11, 11, 11]  # exact, and the reads (opened at the default) did not move it
