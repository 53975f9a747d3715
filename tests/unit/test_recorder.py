"""The run recorder (gcs/adapters/recorder.py) on a real folder: what a reader (or a
crash) finds on disk while and after it writes."""

from __future__ import annotations

import json
import math

import pytest

from gcs.adapters.recorder import RunRecorder, default_run_dir, event_row


def lines(path) -> list[dict]:
    return [json.loads(x) for x in path.read_text(encoding="utf-8").splitlines()]


def test_events_are_one_json_object_a_line_and_on_disk_as_written(tmp_path):
    with RunRecorder(tmp_path / "run") as rec:
        rec.event(1.5, "phase", {"from": "preflight", "to": "takeoff"})
        # Another reader (tandem run's watcher, a crash post-mortem) sees it now, not at close.
        assert lines(tmp_path / "run" / "events.jsonl") == [{"t_s": 1.5, "kind": "phase", "from": "preflight", "to": "takeoff"}]
        rec.event(2.0, "stopped")
        got = lines(tmp_path / "run" / "events.jsonl")
        assert [e["kind"] for e in got] == ["phase", "stopped"]
        assert got[1] == {"t_s": 2.0, "kind": "stopped"}


def test_event_time_is_rounded_to_a_microsecond(tmp_path):
    with RunRecorder(tmp_path) as rec:
        rec.event(1.23456789, "x")
    assert lines(tmp_path / "events.jsonl")[0]["t_s"] == 1.234568


def test_a_payloads_own_kind_and_t_s_do_not_overwrite_the_events(tmp_path):
    """A failsafe's payload is the mission's entry, which has its own ``kind`` (the
    failsafe's) and ``t_s``: the event stays a 'failsafe' at its time."""
    entry = {"t_s": 3.1234, "kind": "mocap_lost", "detail": "uav1", "phase": "cooperative"}
    with RunRecorder(tmp_path) as rec:
        rec.event(3.123456, "failsafe", entry)
    (ev,) = lines(tmp_path / "events.jsonl")
    assert ev["kind"] == "failsafe" and ev["t_s"] == 3.123456
    assert ev["data_kind"] == "mocap_lost" and ev["data_t_s"] == 3.1234
    assert ev["detail"] == "uav1" and ev["phase"] == "cooperative"
    assert entry["kind"] == "mocap_lost"  # the caller's dict is not modified
    assert event_row(3.123456, "failsafe", entry) == ev  # the driver's in-memory events are the same object


def test_telemetry_rows_reach_the_file_within_50_rows_and_all_at_close(tmp_path):
    rec = RunRecorder(tmp_path)
    try:
        for i in range(50):
            rec.telemetry({"schema": "tandem.telemetry.v1", "t_s": i * 0.01, "i": i})
        # Every 50th row flushes: half a second at 100 Hz is what a crash may lose.
        assert [r["i"] for r in lines(tmp_path / "telemetry.jsonl")] == list(range(50))
        for i in range(50, 60):
            rec.telemetry({"i": i})
    finally:
        rec.close()
    assert [r["i"] for r in lines(tmp_path / "telemetry.jsonl")] == list(range(60))


def test_telemetry_every_n_keeps_every_nth_row(tmp_path):
    with RunRecorder(tmp_path, telemetry_every=3) as rec:
        for i in range(1, 10):
            rec.telemetry({"i": i})
    assert [r["i"] for r in lines(tmp_path / "telemetry.jsonl")] == [3, 6, 9]


def test_metrics_json_is_written_atomically_with_no_tmp_left(tmp_path):
    with RunRecorder(tmp_path) as rec:
        p = rec.write_json("metrics.json", {"schema": "tandem.metrics.v1", "completed": True})
        assert p == tmp_path / "metrics.json"
        rec.write_json("metrics.json", {"schema": "tandem.metrics.v1", "completed": False})  # replaces
    assert json.loads((tmp_path / "metrics.json").read_text())["completed"] is False
    assert sorted(x.name for x in tmp_path.iterdir()) == ["events.jsonl", "metrics.json", "telemetry.jsonl"]


def test_nan_and_infinity_are_written_as_null_everywhere(tmp_path):
    bad = {"a": math.nan, "b": [1.0, math.inf, (-math.inf, 2.0)], "c": {"d": math.nan}, "e": 3}
    want = {"a": None, "b": [1.0, None, [None, 2.0]], "c": {"d": None}, "e": 3}
    with RunRecorder(tmp_path) as rec:
        rec.event(0.0, "x", bad)
        rec.telemetry(bad)
        rec.write_json("metrics.json", bad)
    # json.loads would accept NaN; the strict parse rejects anything that is not JSON.
    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))

    ev = strict((tmp_path / "events.jsonl").read_text())
    assert {k: ev[k] for k in want} == want
    assert strict((tmp_path / "telemetry.jsonl").read_text()) == want
    assert strict((tmp_path / "metrics.json").read_text()) == want


def test_close_is_idempotent_and_exit_closes_on_error(tmp_path):
    rec = RunRecorder(tmp_path)
    rec.event(0.0, "x")
    rec.close()
    rec.close()
    with pytest.raises(ValueError):
        rec.event(1.0, "after close")  # a closed file, not a silent drop
    with pytest.raises(RuntimeError), RunRecorder(tmp_path / "b") as rec2:
        rec2.event(0.0, "before the error")
        raise RuntimeError("boom")
    assert rec2._events.closed and rec2._telemetry.closed
    assert lines(tmp_path / "b" / "events.jsonl")[0]["kind"] == "before the error"


def test_reopening_a_folder_appends(tmp_path):
    with RunRecorder(tmp_path) as rec:
        rec.event(0.0, "first")
        rec.telemetry({"i": 1})
    with RunRecorder(tmp_path) as rec:
        rec.event(1.0, "second")
        rec.telemetry({"i": 2})
    assert [e["kind"] for e in lines(tmp_path / "events.jsonl")] == ["first", "second"]
    assert [r["i"] for r in lines(tmp_path / "telemetry.jsonl")] == [1, 2]


def test_default_run_dir_never_reuses_a_folder(tmp_path):
    a = default_run_dir(tmp_path)
    a.mkdir()
    b = default_run_dir(tmp_path)
    assert b != a and not b.exists() and b.parent == tmp_path


def test_dumps_writes_what_json_would_with_nan_and_infinity_as_null():
    """dumps (every telemetry row, every event) goes through msgspec for speed; what it
    writes must read back as the json module's output of the cleaned object."""
    import json
    import math

    import numpy as np

    from gcs.adapters.recorder import _clean, dumps

    row = {"t_s": 1.25, "est": {"uav1": [0.1, -2e-7, 1e300, float("nan")]}, "drive": (0.4, -math.inf),
           "np": np.float64(0.5), "n32": np.float32(np.nan), "i": np.int64(7), "s": "caf\u00e9", "ok": True,
           "none": None, 1.5: "float key"}
    text = dumps(row)
    assert json.loads(text) == json.loads(json.dumps(_clean({k: (v.item() if hasattr(v, "item") else v)
                                                              for k, v in row.items()})))
    assert json.loads(text)["est"]["uav1"][3] is None and json.loads(text)["drive"] == [0.4, None]
    assert dumps({"a": [1, 2.5]}) == '{"a":[1,2.5]}'  # compact, one line
