"""Streamed solution bag, batch Calibration CDR, parallel plots, IGRF-free ECI positions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rocket_ads import bag_io
from rocket_ads.postflight import assemble, products
from rocket_ads.postflight import plots as plotting


def _oracle_bag(s: Any, path: Path) -> None:
    """The solution bag written the straightforward way: whole-flight payloads, messages
    serialised by the typestore, plain ``bag_io.BagWriter.write_raw`` (the pre-streaming code)."""
    ts = products.solution_typestore()
    payloads = []
    for which, q, w, sw in (
        ("filter", s.q_filt, s.w_filt, s.sigma_w_filt),
        ("smoother", s.q_smooth, s.w_smooth, s.sigma_w_smooth),
    ):
        pose, twist = products.odometry_covariances(q, s.P_att(which), sw, s.pos_sigma)
        payloads.append(products.odometry_cdr_batch(ts, s.t_ns, q, w, s.pos_eci, pose, twist))
    cal = [
        bytes(ts.serialize_cdr(products._calibration_msg(ts, int(t), s, s.cal_filt[i],
                                                         s.cal_filt_sigma[i], "filter"),
                               products.CALIBRATION_MSGTYPE))
        for i, t in enumerate(s.cal_filt_t_ns)
    ]  # fmt: skip
    t_end = int(max(s.t_ns[-1], s.cal_filt_t_ns[-1]))
    cal.append(bytes(ts.serialize_cdr(
        products._calibration_msg(ts, t_end, s, s.cal_smooth, s.cal_smooth_sigma, "smoother"),
        products.CALIBRATION_MSGTYPE)))  # fmt: skip
    ev = [(int(t), 0, i) for i, t in enumerate(s.t_ns)]
    ev += [(int(t), 1, i) for i, t in enumerate(s.t_ns)]
    ev += [(int(t), 2, i) for i, t in enumerate(list(s.cal_filt_t_ns) + [t_end])]
    names = ["/ads/filtered/odometry", "/ads/smoothed/odometry", "/ads/calibration"]
    with bag_io.BagWriter(path, typestore=ts) as w:
        w.add_topic(names[0], "nav_msgs/msg/Odometry")
        w.add_topic(names[1], "nav_msgs/msg/Odometry")
        w.add_topic(names[2], products.CALIBRATION_MSGTYPE)
        for t, st, i in sorted(ev):
            w.write_raw(names[st], t, cal[i] if st == 2 else payloads[st][i].tobytes())


@pytest.mark.parametrize("block", [7, 64, 100_000])
def test_streamed_bag_is_byte_identical_to_the_simple_writer(
    tmp_path: Path, solution_factory: Any, monkeypatch: pytest.MonkeyPatch, block: int
) -> None:
    s = solution_factory(150, pos_eci=np.full((150, 3), 7.0), pos_sigma=np.full((150, 3), 2.0))
    # the calibration history shares stamps with the samples: the tie order is exercised
    assert s.cal_filt_t_ns.size >= 2
    monkeypatch.setattr(products, "BAG_BLOCK", block)
    ref, new = tmp_path / "ref" / "solution", tmp_path / "new" / "solution"
    _oracle_bag(s, ref)
    counts = products.write_solution_bag(s, new)
    assert counts[products.TOPIC_FILTERED] == 150
    for name in ("solution.mcap", "metadata.yaml"):
        assert (new / name).read_bytes() == (ref / name).read_bytes(), name
    with bag_io.BagReader(new) as r:  # counts and the BLAKE2b checksums verify
        got = r.collect_raw(list(r.topics))
    assert sum(len(v[0]) for v in got.values()) == 300 + s.cal_filt_t_ns.size + 1


def test_calibration_batch_matches_rosbags(solution_factory: Any) -> None:
    s = solution_factory(40)
    ts = products.solution_typestore()
    rng = np.random.default_rng(2)
    m = 6
    t = s.t_ns[:m] + 3
    v, sg = rng.normal(size=(m, 26)), rng.random((m, 26))
    v[1, 4] = np.nan
    got = products.calibration_cdr_batch(ts, s, t, v, sg, "filter")
    assert len(got) == m
    for i in range(m):
        want = ts.serialize_cdr(products._calibration_msg(ts, int(t[i]), s, v[i], sg[i], "filter"),
                                products.CALIBRATION_MSGTYPE)  # fmt: skip
        assert got[i] == bytes(want)
    assert products.calibration_cdr_batch(ts, s, t[:0], v[:0], sg[:0], "filter") == []


def test_parallel_plots_write_the_same_files(tmp_path: Path, solution_factory: Any) -> None:
    s = solution_factory(400)
    a = products.write_products(s, tmp_path / "par", parallel_plots=True)
    b = products.write_products(s, tmp_path / "ser", parallel_plots=False)
    assert plotting.plot_files(s) == plotting.PLOT_FILES  # (with truth: all of them)
    for name in plotting.PLOT_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    import json

    pa = json.loads((a / "summary.json").read_text())["products"]
    assert pa["plots"] == list(plotting.PLOT_FILES)
    assert pa["files"] == json.loads((b / "summary.json").read_text())["products"]["files"]


def test_parallel_plot_failure_is_raised_in_the_parent(
    tmp_path: Path, solution_factory: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = solution_factory(50)

    def boom(*args: Any, **kwargs: Any) -> None:
        raise ValueError("plot child failed on purpose")

    monkeypatch.setattr(plotting, "plot_innovations", boom)
    with pytest.raises(ValueError, match="on purpose"):
        products.write_products(s, tmp_path / "o", parallel_plots=True)
    assert list(tmp_path.iterdir()) == []


def test_position_track_is_bit_identical_to_the_reference_model() -> None:
    from rocket_ads.reference import ReferenceModel

    t0 = 1_120_996_800_000_000_000
    pt = t0 + np.arange(0, 60_000_000_000, 100_000_000, dtype=np.int64)
    x = (pt - t0) * 1e-9
    lat, lon, alt = 69.29 + 1e-3 * x, 16.02 + 2e-4 * x, 1e3 * x - 4.0 * x * x
    q = t0 + np.arange(-900_000_000, 61_000_000_000, 4_999_999, dtype=np.int64)
    a, na = assemble.positions_eci(ReferenceModel(pt, lat, lon, alt), q)
    b, nb = assemble.positions_eci((pt, np.c_[lat, lon, alt]), q)
    assert na == nb > 0
    assert np.array_equal(a, b, equal_nan=True)
