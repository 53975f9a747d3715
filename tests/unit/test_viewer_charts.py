"""What the live charts may send the page (gcs.adapters.viewer.charts.chart_columns):
never empty columns (viser's uPlot x range turns NaN for good on them) and never a
NaN value (uPlot's auto scale turns NaN on one)."""

from __future__ import annotations

import math

import numpy as np

from gcs.adapters.viewer.charts import chart_columns

NAN = math.nan


def test_no_rows_yet_gives_one_placeholder_row_at_now():
    cols = chart_columns(np.zeros((0, 3)), t_min_s=-math.inf, t_now_s=4.5)
    assert len(cols) == 3 and all(len(c) == 1 for c in cols)
    assert cols[0][0] == 4.5 and np.isnan(cols[1][0]) and np.isnan(cols[2][0])


def test_placeholder_time_is_finite_before_any_frame():
    cols = chart_columns(np.zeros((0, 5)), t_min_s=-math.inf, t_now_s=-math.inf)
    assert len(cols) == 5 and cols[0][0] == 0.0


def test_rows_with_a_nan_and_rows_out_of_the_window_are_left_out():
    rows = np.array([
        [1.0, 0.1, 0.2],   # before the window
        [2.0, NAN, 0.2],   # outside the cooperative phase: NaN errors
        [3.0, 0.3, 0.4],
        [4.0, 0.5, NAN],
        [5.0, 0.6, 0.7],
    ])  # fmt: skip
    t, a, b = chart_columns(rows, t_min_s=1.5, t_now_s=5.0)
    assert t.tolist() == [3.0, 5.0] and a.tolist() == [0.3, 0.6] and b.tolist() == [0.4, 0.7]
    assert all(c.flags["C_CONTIGUOUS"] and c.dtype == np.float64 for c in (t, a, b))


def test_only_nan_rows_give_the_placeholder_not_nothing():
    rows = np.array([[1.0, NAN, NAN], [2.0, NAN, NAN]])
    t, a, _b = chart_columns(rows, t_min_s=0.0, t_now_s=2.0)
    assert t.tolist() == [2.0] and np.isnan(a[0])
