"""The PNG plots: valid, non-trivial images for every kind of solution; peak-keeping decimation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rocket_ads.postflight import plots


def test_write_plots_without_truth(tmp_path: Path, solution_factory: Any, check_png: Any) -> None:
    """(The plots with truth are checked on the products of test_products.py.)"""
    s = solution_factory(400, truth=False)
    seen: list[float] = []
    paths = plots.write_plots(s, tmp_path, progress=seen.append)
    assert [p.name for p in paths] == ["attitude.png", "calibration.png", "innovations.png"]
    assert seen == pytest.approx([1 / 3, 2 / 3, 1.0])
    for p in paths:
        check_png(p)
    with pytest.raises(ValueError, match="no truth"):  # nothing to draw the error against
        plots.plot_attitude_error(s, tmp_path / "attitude_error.png")


def test_plots_without_innovations_or_history(
    tmp_path: Path, solution_factory: Any, check_png: Any
) -> None:
    s = solution_factory(
        50, truth=False,
        tam_t_ns=np.zeros(0, np.int64), tam_nu=np.zeros((0, 3)), tam_S=np.zeros((0, 3, 3)),
        tam_accepted=None, dss_accepted=None,
        dss_t_ns=np.zeros(0, np.int64), dss_nu=np.zeros(0), dss_S=np.zeros(0),
        cal_filt_t_ns=np.zeros(0, np.int64), cal_filt=np.zeros((0, 26)),
        cal_filt_sigma=np.zeros((0, 26)), cal_constancy=None, meta={},
    )  # fmt: skip
    for p in plots.write_plots(s, tmp_path, which=("calibration.png", "innovations.png")):
        check_png(p)


def test_decimation_keeps_extremes() -> None:
    rng = np.random.default_rng(5)
    y = rng.normal(size=(50_000, 2))
    y[12_345, 0] = 40.0
    y[33_333, 1] = -55.0
    idx = plots.decimation_index(y, nbins=500)
    assert idx.size <= 500 * 5 + 1
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == y.shape[0] - 1
    assert 12_345 in idx and 33_333 in idx
    # every bin keeps its own min and max of each column
    edges = np.linspace(0, y.shape[0], 501).astype(int)
    for b in (0, 17, 250, 499):
        seg = slice(edges[b], edges[b + 1])
        kept = idx[(idx >= edges[b]) & (idx < edges[b + 1])]
        for c in range(2):
            assert y[kept, c].max() == y[seg, c].max()
            assert y[kept, c].min() == y[seg, c].min()
    short = plots.decimation_index(np.arange(10.0), nbins=500)
    np.testing.assert_array_equal(short, np.arange(10))


def test_attitude_plot_with_the_part_before_the_start(
    tmp_path: Path, solution_factory: Any, check_png: Any
) -> None:
    """The carried-back part is drawn too (at negative times): the x axis reaches back to it."""
    import dataclasses

    from rocket_ads.attitude import normalize
    from rocket_ads.postflight.solution import PreStart

    s = solution_factory(400, truth=False)
    k = 300
    dt = int(s.t_ns[1] - s.t_ns[0])
    t = s.t_ns[0] - dt * np.arange(k, 0, -1)
    q = normalize(np.tile(s.q_smooth[0], (k, 1)))
    P = np.tile(np.diag([1e-3, 1e-4, 1e-4]), (k, 1, 1)) * np.linspace(3, 1, k)[:, None, None]
    pre = PreStart(t, q, P, np.tile(s.w_smooth[0], (k, 1)), np.full((k, 3), 1e-3))
    s = dataclasses.replace(s, pre=pre)
    fig = plots._new_figure(11, 11)
    plots._attitude_axes(fig, s)
    lo = min(ax.get_xlim()[0] for ax in fig.axes)
    assert lo <= float(s.seconds(t[0]))
    check_png(plots.plot_attitude(s, tmp_path / "attitude.png"))


def test_titles_say_when_the_bounds_include_the_field_error() -> None:
    from types import SimpleNamespace

    yes = SimpleNamespace(meta={"reference_field_error": {"sigma_nT": 90.0, "considered": True}})
    no = SimpleNamespace(meta={"reference_field_error": {"sigma_nT": 90.0, "considered": False}})
    assert "90 nT reference-field error" in plots._field_note(yes)  # type: ignore[arg-type]
    assert plots._field_note(no) == "" and plots._field_note(SimpleNamespace(meta={})) == ""  # type: ignore[arg-type]
