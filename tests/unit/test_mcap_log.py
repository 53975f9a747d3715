"""run.mcap from `tandem simulate --out`: read back with the `mcap` reader, complete and
as a copy taken mid-run (the bytes a SIGKILL at that moment would leave on disk)."""

import json
import shutil
from collections import Counter

import pytest
from mcap.reader import make_reader

from gcs.adapters.mcap_log import FLUSH_EVERY_S, MCAP0_MAGIC, McapLog
from gcs.config import load_config
from vehicles_sim.inprocess import simulate


def _read(path):
    counts, last_ns, msgs = Counter(), 0, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] += 1
            last_ns = max(last_ns, message.log_time)
            msgs.setdefault(channel.topic, []).append(json.loads(message.data))
    return counts, last_ns, msgs


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    snaps = []

    def on_cycle(t_s, out, uavs, ugv):
        # Off the flush boundaries on purpose: the copy must end at the last flush.
        if len(snaps) < 2 and t_s >= 6.23 + 7.0 * len(snaps):
            dst = d / f"snap{len(snaps)}.mcap"
            shutil.copyfile(d / "run" / "run.mcap", dst)
            snaps.append((t_s, dst))

    res = simulate(load_config(), out_dir=d / "run", on_cycle=on_cycle)
    assert res.completed
    return d / "run", snaps


def test_complete_file_has_its_summary_and_one_drive_per_telemetry_row(run):
    run_dir, _ = run
    data = (run_dir / "run.mcap").read_bytes()
    assert data.startswith(MCAP0_MAGIC) and data.endswith(MCAP0_MAGIC)
    with open(run_dir / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 10_000
    counts, _, msgs = _read(run_dir / "run.mcap")
    rows = [json.loads(x) for x in (run_dir / "telemetry.jsonl").read_text().splitlines()]
    assert counts["/drive"] == counts["/tf"] == len(rows)
    assert counts["/truth/uav1"] == sum("uav1" in r["truth"] for r in rows)
    assert summary.statistics.channel_message_counts  # indexed: Foxglove seeks with it
    assert [m["phase"] for m in msgs["/phase"]][-1] == "done"


def test_a_copy_taken_mid_run_reads_up_to_the_last_flush(run):
    """No summary, no real footer: ``make_reader(...).iter_messages()`` still reads it,
    and it lacks at most FLUSH_EVERY_S of the run."""
    _, snaps = run
    assert len(snaps) == 2
    prev = 0
    for t_s, path in snaps:
        counts, last_ns, _ = _read(path)
        with open(path, "rb") as f:
            assert make_reader(f).get_summary() is None  # the provisional footer has none
        assert t_s - FLUSH_EVERY_S - 0.02 <= last_ns / 1e9 <= t_s
        assert counts["/drive"] > prev and counts["/path"] == 1
        prev = counts["/drive"]


def test_an_item_that_fails_is_counted_not_raised(tmp_path):
    """The log runs inside the GCS cycle: an item it cannot write is counted and
    skipped, never raised into the loop, and the file stays readable."""
    log = McapLog(tmp_path / "run.mcap", load_config())
    log.cycle(1.0, [], object(), None)  # not a StationOutput: fails after /path was written
    assert log.errors == 1
    log.close()
    log.close()  # idempotent
    counts, _, _ = _read(tmp_path / "run.mcap")
    assert counts == Counter({"/path": 1})


def test_background_hooks_only_queue_and_the_owner_pumps_them(tmp_path):
    """The wall-clock GCS's mode: a hook is a deque append (no writer thread to take the
    GIL while the cycle runs); the loop writes items with pump() between frames, and
    close() writes what is left."""
    import threading
    from types import SimpleNamespace as NS

    threads = threading.active_count()
    log = McapLog(tmp_path / "run.mcap", load_config(), background=True)
    assert threading.active_count() == threads
    sp = NS(roll_rad=0.01, pitch_rad=-0.02, yaw_rad=0.3, thrust=0.5)
    out = NS(phase="cooperative", drive=NS(speed_mps=0.4, steer_rad=0.1), ugv_s_ref_m=1.0,
             followers={"uav1": NS(setpoint=sp, reference=NS(position_m=(1.0, 2.0, 1.0)))})
    for i in range(5):
        log.cycle(1.0 + 0.01 * i, [], out, {"est": {}, "truth": {}})
    assert log.pending == 5 and log.messages == 0  # nothing encoded in the hooks
    assert log.pump(2) == 2 and log.pending == 3 and log.messages > 0
    log.close()
    assert log.pending == 0 and log.errors == 0
    counts, _, msgs = _read(tmp_path / "run.mcap")
    assert counts["/drive"] == 5 and counts["/setpoint/uav1"] == 5
    assert msgs["/drive"][0] == {"speed_mps": 0.4, "steer_rad": 0.1, "s_ref_m": 1.0}
