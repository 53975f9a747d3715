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
