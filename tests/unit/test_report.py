"""`tandem report RUN_DIR` on a folder written by `tandem simulate --out`: the PNG is
redrawn, the metrics table printed, the replayed series agree with the run's own
metrics, and every title, legend and text of the figure lies inside it."""

import json

import pytest
from matplotlib import pyplot as plt
from PIL import Image

from gcs.adapters.report import DPI, draw_report, read_jsonl, series_from_telemetry
from gcs.cli import main
from gcs.config import load_config
from gcs.core.control.trajectory import Path
from gcs.core.metrics import MetricsAccumulator
from gcs.core.station import formation_params


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim") / "run"
    assert main(["simulate", "--out", str(d)]) == 0
    return d


def _series(run_dir):
    cfg = load_config()
    tr = cfg.trajectory
    path = Path.from_waypoints(tr.waypoints_m, spacing_m=tr.spacing_m)
    rows = read_jsonl(run_dir / "telemetry.jsonl")
    series, source = series_from_telemetry(rows, path, formation_params(cfg))
    return cfg, path, series, source


def test_report_redraws_the_png_and_prints_the_table(run_dir, capsys):
    png = run_dir / "report.png"
    png.unlink()
    capsys.readouterr()
    assert main(["report", str(run_dir)]) == 0
    out = capsys.readouterr().out
    m = json.loads((run_dir / "metrics.json").read_text())
    assert "ugv.lateral_max_m" in out and f"{m['ugv']['lateral_max_m']:.4f}" in out
    assert "<= 0.08" in out  # the paper's bound beside uav.x_max_m
    with Image.open(png) as im:
        assert im.size == (16 * DPI, 13 * DPI)
        # Not a blank canvas: the panels drew lines in colour.
        colours = im.convert("RGB").getcolors(maxcolors=1 << 20)
        assert colours is not None and len(colours) > 200


def test_not_a_run_folder_is_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no telemetry.jsonl" in capsys.readouterr().err


def test_replayed_series_gives_the_runs_metrics(run_dir):
    """The report draws what the run scored: replaying telemetry.jsonl (truth rounded to
    0.1 mm) through the accumulator reproduces metrics.json's maxima."""
    cfg, path, series, source = _series(run_dir)
    assert source == "truth"
    acc = MetricsAccumulator(path, formation_params(cfg))
    acc.series = series
    got = acc.summary()
    m = json.loads((run_dir / "metrics.json").read_text())
    for key in ("lateral_max_m", "longitudinal_max_m"):
        assert got["ugv"][key] == pytest.approx(m["ugv"][key], abs=1e-3), key
    for key in ("x_max_m", "y_max_m", "z_max_m"):
        assert got["uav"][key] == pytest.approx(m["uav"][key], abs=2e-3), key
    for key in ("yaw_max_deg", "roll_max_deg", "pitch_max_deg"):
        assert got["uav"][key] == pytest.approx(m["uav"][key], abs=0.1), key


def test_titles_legends_and_text_fit_inside_the_figure(run_dir):
    """What clipped before (the UAV panel's title): every title, axis label, legend and
    the metrics text lies inside the canvas, and no title runs into another panel."""
    cfg, path, series, _ = _series(run_dir)
    m = json.loads((run_dir / "metrics.json").read_text())
    fig = draw_report(path=path, series=series, metrics=m)
    try:
        fig.set_dpi(DPI)
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        W, H = fig.canvas.get_width_height()
        boxes = []
        for ax in fig.axes:
            artists = [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
            if ax.get_legend() is not None:
                artists.append(ax.get_legend())
            for a in artists:
                if not a.get_visible() or (hasattr(a, "get_text") and not a.get_text()):
                    continue
                bb = a.get_window_extent(r)
                assert bb.x0 >= -1 and bb.y0 >= -1 and bb.x1 <= W + 1 and bb.y1 <= H + 1, (
                    f"{type(a).__name__} {getattr(a, 'get_text', lambda: '')()!r} outside the figure: {bb}")
            boxes.append((ax, ax.title.get_window_extent(r)))
        assert len(fig.axes) == 9
        for ax, tb in boxes:
            for other in fig.axes:
                if other is not ax and other.name != "3d":
                    assert not tb.overlaps(other.get_window_extent(r)), f"title {ax.get_title()!r} overlaps a panel"
        titles = " ".join(ax.get_title() for ax in fig.axes)
        for fig_no in ("Fig. 8", "Fig. 9", "Fig. 10", "Fig. 11"):
            assert fig_no in titles
        # The paper's bounds are drawn: dashed horizontal lines at +-0.1 m on the UGV panel.
        ugv_ax = next(ax for ax in fig.axes if ax.get_title().startswith("UGV tracking"))
        dashed = {round(ln.get_ydata()[0], 3) for ln in ugv_ax.lines if ln.get_linestyle() == "--"}
        assert dashed == {0.1, -0.1}
    finally:
        plt.close(fig)
