"""write_products: every product, its format, the solution bag and the atomic folder swap."""

from __future__ import annotations

import csv
import json
import os
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from rocket_ads.postflight import plots as plotting
from rocket_ads.postflight import products
from rocket_ads.postflight.products import (
    OutputDirError,
    check_out_dir,
    format_stamp,
    write_products,
)
from rocket_ads.postflight.solution import PostflightSolution

N = 120


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory, solution_factory: Any) -> dict[str, Any]:
    """Products of one solution with truth (plots on) and one without (plots off; the
    no-truth plots are covered by test_plots.py), written once."""
    out: dict[str, Any] = {}
    for truth in (True, False):
        s = solution_factory(N, truth=truth, dt_ns=100_000_003)  # 12 s, first sun at 3 s
        d = tmp_path_factory.mktemp("prod") / ("with_truth" if truth else "no_truth")
        seen: list[float] = []
        write_products(s, d, progress=seen.append, plots=truth)
        out[truth] = (s, d, seen)
    return out


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _stamp_ns(text: str) -> int:
    ns = Decimal(text) * 1_000_000_000
    assert ns == ns.to_integral_value()
    return int(ns)


@pytest.mark.parametrize("truth", [True, False])
def test_every_product_present(made: dict[str, Any], truth: bool, check_png: Any) -> None:
    _, d, seen = made[truth]
    names = {p.name for p in d.iterdir()}
    pngs = {"attitude.png", "attitude_error.png", "calibration.png", "innovations.png"}
    pngs = pngs if truth else set()
    assert names == {"attitude.csv", "calibration.csv", "summary.json", "solution"} | pngs
    for p in pngs:
        check_png(d / p)
    assert (d / "solution" / "metadata.yaml").is_file()
    assert list((d / "solution").glob("*.mcap"))
    assert not [p for p in d.parent.iterdir() if p.name.startswith(".")], "temporary left over"
    assert not [p for p in d.rglob(".*")], "hidden partial files inside the products"
    assert seen and seen[-1] == 1.0 and all(b >= a for a, b in zip(seen, seen[1:]))


def test_attitude_csv(made: dict[str, Any]) -> None:
    s, d, _ = made[True]
    header, rows = _read_csv(d / "attitude.csv")
    assert header == "t,qx,qy,qz,qw,sigma_x,sigma_y,sigma_z,wx,wy,wz".split(",")
    assert len(rows) == s.n
    t = np.array([_stamp_ns(r[0]) for r in rows], dtype=np.int64)
    np.testing.assert_array_equal(t, s.t_ns)  # exact int64 round trip
    assert all(len(r[0].split(".")[1]) == 9 for r in rows)
    vals = np.array([[float(x) for x in r[1:]] for r in rows])
    np.testing.assert_array_equal(vals[:, 0:4], s.q_smooth)  # %.17g is exact
    np.testing.assert_array_equal(vals[:, 4:7], s.sigma_smooth)
    np.testing.assert_array_equal(vals[:, 7:10], s.w_smooth)


def test_format_stamp() -> None:
    assert format_stamp(1_767_225_600_000_000_001) == "1767225600.000000001"
    assert format_stamp(0) == "0.000000000"
    assert format_stamp(-1) == "-0.000000001"
    assert format_stamp(-1_500_000_000) == "-1.500000000"
    t = np.int64(2**62 + 12345)
    assert _stamp_ns(format_stamp(t)) == int(t)


@pytest.mark.parametrize("truth", [True, False])
def test_calibration_csv(made: dict[str, Any], truth: bool) -> None:
    s, d, _ = made[truth]
    header, rows = _read_csv(d / "calibration.csv")
    want = ["name", "estimate", "sigma", "unit", "source"] + (["truth"] if truth else [])
    assert header == want
    assert len(rows) == 52
    filt = [r for r in rows if r[4] == "filter"]
    smo = [r for r in rows if r[4] == "smoother"]
    assert [r[0] for r in filt] == list(s.cal_names) == [r[0] for r in smo]
    assert [r[3] for r in smo] == list(s.cal_units)
    np.testing.assert_array_equal([float(r[1]) for r in filt], s.cal_filt[-1])
    np.testing.assert_array_equal([float(r[2]) for r in filt], s.cal_filt_sigma[-1])
    np.testing.assert_array_equal([float(r[1]) for r in smo], s.cal_smooth)
    np.testing.assert_array_equal([float(r[2]) for r in smo], s.cal_smooth_sigma)
    if truth:
        np.testing.assert_array_equal([float(r[5]) for r in smo], s.truth_cal)


def _strict_json(path: Path) -> dict[str, Any]:
    def no_nan(x: str) -> None:
        raise AssertionError(f"non-standard JSON constant {x}")

    return json.loads(path.read_text(), parse_constant=no_nan)


def test_summary_error_statistics_independent(made: dict[str, Any]) -> None:
    s, d, _ = made[True]
    js = _strict_json(d / "summary.json")
    t_from = s.meta["first_sun_t_ns"] + 5_000_000_000
    es = js["error_statistics"]
    assert es["from_t_ns"] == t_from
    keep = s.t_ns >= t_from
    assert es["n_samples"] == int(keep.sum()) > 10
    for which, q, sig in (
        ("filter", s.q_filt, s.sigma_filt),
        ("smoother", s.q_smooth, s.sigma_smooth),
    ):
        r = Rotation.from_quat(q[keep]).inv() * Rotation.from_quat(s.truth_q[keep])
        deg = np.degrees(r.magnitude())
        da = r.as_rotvec()
        g = es[which]
        assert g["mean_deg"] == pytest.approx(deg.mean(), rel=1e-9)
        assert g["max_deg"] == pytest.approx(deg.max(), rel=1e-9)
        assert g["rms_deg"] == pytest.approx(np.sqrt((deg**2).mean()), rel=1e-9)
        np.testing.assert_allclose(g["inside_3sigma"], (np.abs(da) <= 3 * sig[keep]).mean(axis=0))
    assert js["error_statistics_all"]["n_samples"] == s.n
    # run facts and NIS figures
    assert js["run"]["inputs"] == {"bag": "synthetic"}
    assert js["run"]["init_residual_deg"] == pytest.approx(0.3)
    assert js["samples"]["n_gyro"] == s.n and js["samples"]["t_start_ns"] == int(s.t_ns[0])
    assert js["samples"]["t_start_utc"] == "2026-01-01T00:00:00.123456789Z"
    nis = s.nis_stats()
    assert js["nis"]["tam"]["mean_nis"] == pytest.approx(nis["tam"]["mean_nis"])
    assert js["nis"]["dss"]["bounds"] == pytest.approx(nis["dss"]["bounds"])
    assert js["calibration"]["smoother"] == pytest.approx(s.cal_smooth.tolist())
    assert js["calibration_errors"]["smoother_nerr"] == pytest.approx(
        ((s.cal_smooth - s.truth_cal) / s.cal_smooth_sigma).tolist()
    )
    assert "attitude.csv" in js["products"]["files"]


def test_summary_without_truth(made: dict[str, Any]) -> None:
    _, d, _ = made[False]
    js = _strict_json(d / "summary.json")
    assert js["error_statistics"] is None and js["calibration_errors"] is None
    assert js["samples"]["has_truth"] is False
    assert js["nis"]["tam"]["n_accepted"] > 0


def _read_bag(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """Decode with the definitions embedded in the bag only (no package typestore)."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic.lstrip("/"), []).append(
                (t, reader.deserialize(raw, conn.msgtype))
            )
        types = {c.topic.lstrip("/"): c.msgtype for c in reader.connections}
    assert types == {
        "ads/filtered/odometry": "nav_msgs/msg/Odometry",
        "ads/smoothed/odometry": "nav_msgs/msg/Odometry",
        "ads/calibration": "rocket_ads/msg/Calibration",
    }
    return out


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def test_solution_bag_embedded_definitions_and_content(made: dict[str, Any]) -> None:
    s, d, _ = made[True]
    msgs = _read_bag(d / "solution")
    for topic, q, w in (
        ("ads/filtered/odometry", s.q_filt, s.w_filt),
        ("ads/smoothed/odometry", s.q_smooth, s.w_smooth),
    ):
        got = msgs[topic]
        assert len(got) == s.n
        np.testing.assert_array_equal([t for t, _ in got], s.t_ns)
        np.testing.assert_array_equal([_stamp(m) for _, m in got], s.t_ns)
        m0 = got[0][1]
        assert m0.header.frame_id == "eci" and m0.child_frame_id == "body"
        ori = [m.pose.pose.orientation for _, m in got]
        o = np.array([[v.x, v.y, v.z, v.w] for v in ori])
        np.testing.assert_array_equal(o, q)
        a = np.array([[m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z]
                      for _, m in got])  # fmt: skip
        np.testing.assert_array_equal(a, w)
        assert all(m.pose.covariance[0] == -1.0 for _, m in got)  # no position given
        assert all(m.twist.covariance[0] == -1.0 for _, m in got)
    cal = msgs["ads/calibration"]
    assert len(cal) == s.cal_filt_t_ns.size + 1
    assert [m.source for _, m in cal] == ["filter"] * s.cal_filt_t_ns.size + ["smoother"]
    np.testing.assert_array_equal([_stamp(m) for _, m in cal[:-1]], s.cal_filt_t_ns)
    np.testing.assert_array_equal(cal[3][1].values, s.cal_filt[3])
    np.testing.assert_array_equal(cal[3][1].sigmas, s.cal_filt_sigma[3])
    assert list(cal[-1][1].names) == list(s.cal_names)
    assert list(cal[-1][1].units) == list(s.cal_units)
    np.testing.assert_array_equal(cal[-1][1].values, s.cal_smooth)
    np.testing.assert_array_equal(cal[-1][1].sigmas, s.cal_smooth_sigma)
    assert _stamp(cal[-1][1]) == int(s.t_ns[-1])
    # twist covariance: sigma_w known for the smoother, unknown (-1) for the filter
    sm = msgs["ads/smoothed/odometry"][5][1]
    np.testing.assert_allclose(np.diag(np.reshape(sm.twist.covariance, (6, 6)))[3:],
                               s.sigma_w_smooth[5] ** 2)  # fmt: skip
    assert msgs["ads/filtered/odometry"][5][1].twist.covariance[21] == -1.0


def test_odometry_covariance_in_eci_axes(tmp_path: Path, solution_factory: Any) -> None:
    """The rotational block is the body-axis covariance rotated into ECI: with a strongly
    anisotropic body covariance and a 90 deg rotation the blocks differ visibly."""
    n = 6
    base: PostflightSolution = solution_factory(n)
    p_body = np.diag([1e-4, 4e-6, 9e-6])
    q = np.tile(Rotation.from_euler("zyx", [90.0, 30.0, 10.0], degrees=True).as_quat(), (n, 1))
    pos = np.arange(3 * n, dtype=float).reshape(n, 3) * 1e3
    pos_sig = np.full((n, 3), 7.0)
    s = solution_factory(
        n, q_smooth=q, P_att_smooth=np.tile(p_body, (n, 1, 1)), pos_eci=pos, pos_sigma=pos_sig
    )
    write_products(s, tmp_path / "out", plots=False)
    msgs = _read_bag(tmp_path / "out" / "solution")
    R = Rotation.from_quat(q[0]).as_matrix()  # body -> ECI (SciPy convention, = A(q)^T)
    want = R @ p_body @ R.T  # da_eci = R da_body
    for _, m in msgs["ads/smoothed/odometry"]:
        cov = np.reshape(m.pose.covariance, (6, 6))
        np.testing.assert_allclose(cov[3:, 3:], want, rtol=1e-12, atol=1e-20)
        assert np.abs(cov[3:, 3:] - p_body).max() > 1e-5  # rotated, not the body block
        np.testing.assert_array_equal(np.diag(cov)[:3], 49.0)
        assert np.all(cov[:3, 3:] == 0.0)
    np.testing.assert_array_equal(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
         for _, m in msgs["ads/smoothed/odometry"]], pos)  # fmt: skip
    # Monte Carlo check of the direction: body-axis samples rotated into ECI
    rng = np.random.default_rng(0)
    da_body = rng.multivariate_normal(np.zeros(3), p_body, size=200_000)
    emp = np.cov((da_body @ R.T).T)
    np.testing.assert_allclose(emp, want, atol=2e-6)
    assert base.n == n


def test_fast_cdr_matches_rosbags_serializer(solution_factory: Any) -> None:
    s = solution_factory(5, pos_eci=np.full((5, 3), 1.5), pos_sigma=np.full((5, 3), 2.0))
    ts = products.solution_typestore()
    pose, twist = products.odometry_covariances(s.q_smooth, s.P_att("smoother"), None, s.pos_sigma)
    batch = products.odometry_cdr_batch(ts, s.t_ns, s.q_smooth, s.w_smooth, s.pos_eci, pose, twist)
    t = ts.types
    for k in range(5):
        sec, ns = divmod(int(s.t_ns[k]), 1_000_000_000)
        msg = t["nav_msgs/msg/Odometry"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id="eci"),
            child_frame_id="body",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=1.5, y=1.5, z=1.5),
                    orientation=t["geometry_msgs/msg/Quaternion"](*s.q_smooth[k])),
                covariance=pose[k].ravel()),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](
                    linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    angular=t["geometry_msgs/msg/Vector3"](*s.w_smooth[k])),
                covariance=twist[k].ravel()),
        )  # fmt: skip
        assert batch[k].tobytes() == bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def test_sqlite3_storage(tmp_path: Path, solution_factory: Any) -> None:
    s = solution_factory(10, truth=False)
    write_products(s, tmp_path / "o", plots=False, bag_storage="sqlite3")
    assert list((tmp_path / "o" / "solution").glob("*.db3"))
    msgs = _read_bag(tmp_path / "o" / "solution")
    assert len(msgs["ads/smoothed/odometry"]) == 10
    with pytest.raises(ValueError, match="storage"):
        write_products(s, tmp_path / "p", plots=False, bag_storage="rosbag1")
    assert not (tmp_path / "p").exists()


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("where", ["plots", "bag", "summary"])
def test_failure_leaves_nothing(
    tmp_path: Path, solution_factory: Any, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    s = solution_factory(30)

    def boom(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError(f"injected failure in {where}")

    target = {
        "plots": (plotting, "plot_calibration"),  # after the attitude plots were written
        "bag": (products, "odometry_cdr_batch"),
        "summary": (products, "write_summary"),
    }[where]
    monkeypatch.setattr(*target, boom)
    draw = where == "plots"
    with pytest.raises(RuntimeError, match="injected"):
        write_products(s, tmp_path / "fresh", plots=draw)
    assert list(tmp_path.iterdir()) == []  # neither out_dir nor a temporary

    # an existing products folder stays exactly as it was
    old = tmp_path / "old"
    monkeypatch.undo()
    write_products(solution_factory(12), old, plots=False)
    monkeypatch.setattr(*target, boom)
    before = _snapshot(old)
    with pytest.raises(RuntimeError, match="injected"):
        write_products(s, old, plots=draw)
    assert _snapshot(old) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]


def _previous_products(out: Path, solution_factory: Any, extra: str) -> None:
    """A products folder of an earlier run that also wrote the file ``extra``."""
    write_products(solution_factory(10, truth=False), out, plots=False)
    (out / extra).write_text("from an earlier run")
    summary = json.loads((out / "summary.json").read_text())
    summary["products"]["files"].append(extra)
    (out / "summary.json").write_text(json.dumps(summary))


def test_replaces_existing_folder_on_success(tmp_path: Path, solution_factory: Any) -> None:
    s = solution_factory(15, truth=False)
    out = tmp_path / "run"
    _previous_products(out, solution_factory, "attitude.png")
    write_products(s, out, plots=False)
    names = {p.name for p in out.iterdir()}
    assert "attitude.png" not in names and "attitude.csv" in names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    # normal permissions (umask), not the 0700 of a mkdtemp folder
    umask = os.umask(0)
    os.umask(umask)
    assert (out.stat().st_mode & 0o777) == (0o777 & ~umask)


def test_out_dir_that_is_not_products_is_refused(tmp_path: Path, solution_factory: Any) -> None:
    s = solution_factory(8, truth=False)
    # a folder holding something else (here: a bag) is never replaced
    bag = tmp_path / "flight"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    before = _snapshot(bag)
    with pytest.raises(OutputDirError, match=r"is not a products folder \(metadata.yaml\)"):
        write_products(s, bag, plots=False)
    assert _snapshot(bag) == before
    # a products folder the user added a file to is not replaced either
    out = tmp_path / "run"
    write_products(s, out, plots=False)
    (out / "notes.txt").write_text("mine")
    before = _snapshot(out)
    with pytest.raises(OutputDirError, match=r"holds more than its products \(notes.txt\)"):
        write_products(s, out, plots=False)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight", "run"]  # no temporaries
    # an empty folder is fine
    empty = tmp_path / "empty"
    empty.mkdir()
    assert write_products(s, empty, plots=False) == empty
    assert (empty / "summary.json").is_file()


def test_out_dir_must_keep_clear_of_the_inputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = tmp_path / "flights" / "bag"
    bag.mkdir(parents=True)
    params = tmp_path / "params.yaml"
    params.write_text("x: 1\n")
    for out, rel in [
        (bag, "is"),
        (tmp_path / "flights", "contains"),
        (bag / "products", "lies in"),
        (tmp_path, "contains"),
    ]:
        with pytest.raises(OutputDirError, match=f"{rel} the input"):
            check_out_dir(out, [None, bag, params])
    # a sibling whose name starts like the input's is not inside it
    assert check_out_dir(tmp_path / "flights" / "bag_out", [bag, params]).name == "bag_out"
    # a symbolic link is refused (the replacement would move the link, not the folder)
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "flights", target_is_directory=True)
    with pytest.raises(OutputDirError, match="symbolic link"):
        check_out_dir(link, [])
    # a rosbag2 storage file given as the input stands for its bag folder
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_0.mcap").write_bytes(b"")
    with pytest.raises(OutputDirError, match="lies in the input"):
        check_out_dir(bag / "products", [bag / "bag_0.mcap"])
    # the current directory (or a folder holding it) would be replaced under the process
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    for out in (Path("."), Path(".."), tmp_path / "work"):
        with pytest.raises(OutputDirError, match="current directory"):
            check_out_dir(out, [])
    assert check_out_dir("sub", []) == tmp_path / "work" / "sub"


def test_out_dir_is_a_file(tmp_path: Path, solution_factory: Any) -> None:
    f = tmp_path / "file"
    f.write_text("keep me")
    with pytest.raises(OutputDirError, match="not a directory"):
        write_products(solution_factory(5), f, plots=False)
    assert f.read_text() == "keep me"


def test_position_variance_known_and_unknown_rows(solution_factory: Any) -> None:
    sig = np.full((4, 3), 2.0)
    sig[2] = np.nan  # no covariance at this stamp
    s = solution_factory(4, pos_eci=np.full((4, 3), 1.5), pos_sigma=sig)
    pose, _ = products.odometry_covariances(s.q_smooth, s.P_att("smoother"), None, s.pos_sigma)
    for k in (0, 1, 3):
        np.testing.assert_array_equal(pose[k, :3, :3], np.diag([4.0, 4.0, 4.0]))
    assert pose[2, 0, 0] == -1.0 and not np.any(pose[2, 1:3, :3]) and np.all(np.isfinite(pose))


def test_rows_before_the_start(tmp_path: Path, solution_factory: Any) -> None:
    """With a pre-start part, attitude.csv and the smoothed odometry begin with its rows
    (stamps, attitude, sigma, rate, covariances as written); the filtered odometry does not."""
    import dataclasses

    from rocket_ads.attitude import attitude_matrix, normalize
    from rocket_ads.postflight.solution import PreStart

    s = solution_factory(40, truth=False)
    rng = np.random.default_rng(9)
    k = 25
    dt = int(s.t_ns[1] - s.t_ns[0])
    t = s.t_ns[0] - dt * np.arange(k, 0, -1)
    a = rng.standard_normal((k, 3, 3)) * 1e-2
    pre = PreStart(
        t, normalize(rng.standard_normal((k, 4))), a @ np.swapaxes(a, 1, 2),
        rng.standard_normal((k, 3)), np.full((k, 3), 2e-3),
    )  # fmt: skip
    s = dataclasses.replace(s, pre=pre)
    out = write_products(s, tmp_path / "run", plots=False)
    _, rows = _read_csv(out / "attitude.csv")
    assert len(rows) == k + s.n
    stamps = np.array([_stamp_ns(r[0]) for r in rows], dtype=np.int64)
    np.testing.assert_array_equal(stamps, np.concatenate([t, s.t_ns]))
    vals = np.array([[float(x) for x in r[1:]] for r in rows])
    np.testing.assert_array_equal(vals[:k, 0:4], pre.q)
    np.testing.assert_array_equal(vals[:k, 4:7], pre.sigma)
    np.testing.assert_array_equal(vals[:k, 7:10], pre.w)
    np.testing.assert_array_equal(vals[k:, 0:4], s.q_smooth)
    msgs = _read_bag(out / "solution")
    sm = msgs["ads/smoothed/odometry"]
    assert len(sm) == k + s.n and len(msgs["ads/filtered/odometry"]) == s.n
    np.testing.assert_array_equal([_stamp(m) for _, m in sm], np.concatenate([t, s.t_ns]))
    m = sm[3][1]
    o = m.pose.pose.orientation
    np.testing.assert_array_equal([o.x, o.y, o.z, o.w], pre.q[3])
    cov = np.reshape(m.pose.covariance, (6, 6))[3:, 3:]
    A = attitude_matrix(pre.q[3])
    np.testing.assert_allclose(cov, A.T @ pre.P_att[3] @ A, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.diag(np.reshape(m.twist.covariance, (6, 6)))[3:], 4e-6)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"]["n_pre_start"] == k
    assert summary["products"]["bag_messages"]["ads/smoothed/odometry"] == k + s.n
