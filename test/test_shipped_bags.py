"""The sample flights in ``bags/``: regenerated content equals the committed one, and the
readings agree with an *independent* implementation of MODEL.md's sensor models and of the
J2000 sun (astropy) and IGRF (ppigrf, rotated with astropy) references.

Nothing here calls the project's sensor or reference modules: the oracle is written out
below from MODEL.md with SciPy rotations.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rocket_ads import bag_io

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
import make_bags  # noqa: E402

SAMPLES = {s.name: s for s in make_bags.SAMPLE_BAGS}
DEG = np.pi / 180.0


def _shipped(name: str) -> Path:
    path = REPO / "bags" / name
    if not path.exists():
        pytest.fail(f"bags/{name} is missing: run `make bags`")
    return path


def test_bags_total_size_within_budget() -> None:
    total = sum(p.stat().st_size for p in (REPO / "bags").rglob("*") if p.is_file())
    assert total < 40e6, f"bags/ holds {total / 1e6:.1f} MB (budget 40 MB)"


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_regenerated_bag_equals_committed(name: str, tmp_path: Path) -> None:
    fresh_path = tmp_path / name
    make_bags.build(SAMPLES[name], fresh_path)
    a = bag_io.read_flight(_shipped(name))
    b = bag_io.read_flight(fresh_path)
    # stamps exactly; values to rounding: the same code on another CPU (numpy's SIMD paths)
    # differs in the last bits (measured: 3e-10 nT in the TAM, 3e-9 m in the altitude)
    for field in ("gyro_t_ns", "mag_t_ns", "sun_t_ns", "pos_t_ns"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    for field in ("gyro", "mag", "sun", "lat_deg", "lon_deg", "alt_m"):
        x, y = getattr(a, field), getattr(b, field)
        np.testing.assert_allclose(x, y, rtol=1e-11, atol=1e-9 * np.abs(x).max(), err_msg=field)
    assert a.gyro_variance is not None and b.gyro_variance is not None  # declared (REP-145)
    np.testing.assert_allclose(a.gyro_variance, b.gyro_variance, rtol=1e-14)
    assert a.truth is not None and b.truth is not None
    np.testing.assert_allclose(a.truth.q, b.truth.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.truth.w, b.truth.w, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.truth.calibration, b.truth.calibration)


# --------------------------------------------------------------------------- the oracle


def _cal(truth_cal: np.ndarray) -> dict[str, np.ndarray]:
    c = truth_cal
    return {
        "beta": c[0:3], "e": c[3:6], "lg": c[6:9],
        "rxy": c[9], "rxz": c[10], "ryz": c[11], "lm": c[12:15],
        "ryx": c[15], "rzx": c[16], "rzy": c[17],
        "b": c[18:21], "alpha": c[21:24], "bs": c[24], "de": c[25],
    }  # fmt: skip


def _attitude_matrices(q: np.ndarray) -> np.ndarray:
    """ECI -> body: the transpose of SciPy's body -> ECI rotation of the ROS quaternion."""
    return np.swapaxes(Rotation.from_quat(q).as_matrix(), -1, -2)


@pytest.fixture(scope="module")
def imef() -> bag_io.FlightData:
    return bag_io.read_flight(_shipped("imef"))


def test_gyro_readings_match_independent_model(imef: bag_io.FlightData) -> None:
    assert imef.truth is not None
    c = _cal(imef.truth.calibration)
    ex, ey, ez = c["e"]
    lgx, lgy, lgz = c["lg"]
    Mg = np.array([[lgx, ez, ey], [0.0, lgy, ex], [0.0, 0.0, lgz]])
    # truth rate w_b = (I + Mg) w~ - beta - eta  =>  eta = (I + Mg) w~ - beta - w_b
    eta = imef.gyro @ (np.eye(3) + Mg).T - c["beta"] - imef.truth.w
    dt = np.diff(imef.gyro_t_ns).mean() * 1e-9
    expected = np.array([1.4, 0.3, 0.3]) * DEG / np.sqrt(dt)
    np.testing.assert_allclose(eta.std(axis=0), expected, rtol=0.03)
    # the IMU declares that per-sample variance (angular_velocity_covariance, REP-145)
    assert imef.gyro_variance is not None
    np.testing.assert_allclose(imef.gyro_variance, expected**2, rtol=1e-9)
    assert np.all(np.abs(eta.mean(axis=0)) < 4 * expected / np.sqrt(len(eta)))


def _gcrs_from_itrs_matrices(t_ns: np.ndarray) -> np.ndarray:
    from astropy import units as u
    from astropy.coordinates import GCRS, ITRS, CartesianRepresentation
    from astropy.time import Time
    from astropy.utils import iers

    iers.conf.auto_download = False
    iers.conf.auto_max_age = None
    t = Time(t_ns * 1e-9, format="unix", scale="utc")
    cols = []
    for axis in np.eye(3):
        rep = CartesianRepresentation(*(np.broadcast_to(axis, (len(t), 3)).T * u.one))
        g = ITRS(rep, obstime=t).transform_to(GCRS(obstime=t))
        v = g.cartesian.xyz.value.T
        cols.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    return np.stack(cols, axis=-1)  # (n, 3, 3), columns = ITRS axes in GCRS


def test_magnetometer_readings_match_independent_model(imef: bag_io.FlightData) -> None:
    import ppigrf

    assert imef.truth is not None
    sel = np.arange(0, len(imef.mag_t_ns), 20)  # 10 Hz is plenty for statistics
    t = imef.mag_t_ns[sel]
    lat = np.interp(t, imef.pos_t_ns, imef.lat_deg)
    lon = np.interp(t, imef.pos_t_ns, imef.lon_deg)
    alt = np.interp(t, imef.pos_t_ns, imef.alt_m)
    from datetime import UTC, datetime

    epoch = datetime.fromtimestamp(int(imef.mag_t_ns[0]) // 10**9, tz=UTC).replace(tzinfo=None)
    be, bn, bu = ppigrf.igrf(lon, lat, alt / 1e3, epoch)
    enu = np.stack([np.ravel(be), np.ravel(bn), np.ravel(bu)], axis=1)
    # ENU (geodetic) -> ECEF
    la, lo = np.radians(lat), np.radians(lon)
    E = np.stack([-np.sin(lo), np.cos(lo), np.zeros_like(lo)], axis=1)
    N = np.stack([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)], axis=1)
    U = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=1)
    ecef = enu[:, :1] * E + enu[:, 1:2] * N + enu[:, 2:3] * U
    eci = np.einsum("nij,nj->ni", _gcrs_from_itrs_matrices(t), ecef)
    eci = eci + 50.0  # MODEL.md section 10: the truth-only +50 nT bias on each ECI axis

    gi = np.searchsorted(imef.truth.t_ns, t)
    assert np.array_equal(imef.truth.t_ns[gi], t)
    A = _attitude_matrices(imef.truth.q[gi])
    c = _cal(imef.truth.calibration)
    lmx, lmy, lmz = c["lm"]
    Sm = np.array([[1 + lmx, c["rxy"], c["rxz"]], [c["ryx"], 1 + lmy, c["ryz"]],
                   [c["rzx"], c["rzy"], 1 + lmz]])  # fmt: skip
    model = (np.einsum("nij,nj->ni", A, eci) + c["b"]) @ Sm.T
    resid = imef.mag[sel] - model
    # noise 190 nT per axis, plus a slow Gauss-Markov drift (tens of nT) and the frame
    # difference GCRS vs J2000 (< 0.005 deg ~ 4 nT)
    assert np.all(np.abs(resid.mean(axis=0)) < 100.0), resid.mean(axis=0)
    std = resid.std(axis=0)
    assert np.all((std > 185.0) & (std < 215.0)), std


def test_sun_readings_match_independent_model(imef: bag_io.FlightData) -> None:
    from astropy.coordinates import GCRS, get_sun
    from astropy.time import Time
    from astropy.utils import iers

    iers.conf.auto_download = False
    iers.conf.auto_max_age = None
    assert imef.truth is not None
    assert len(imef.sun_t_ns) > 1000
    t = Time(imef.sun_t_ns * 1e-9, format="unix", scale="utc")
    s = get_sun(t).transform_to(GCRS(obstime=t)).cartesian.xyz.value.T
    s_eci = s / np.linalg.norm(s, axis=1, keepdims=True)
    gi = np.searchsorted(imef.truth.t_ns, imef.sun_t_ns)
    assert np.array_equal(imef.truth.t_ns[gi], imef.sun_t_ns), "sun stamps are gyro stamps"
    A = _attitude_matrices(imef.truth.q[gi])
    c = _cal(imef.truth.calibration)
    phi, theta, psi = c["alpha"]
    # T_bs = R3(psi) R2(theta) R1(phi) (1-2-3); first order T_sb = I - [alpha x] (P-16)
    T_bs = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    T_sb = T_bs.T
    np.testing.assert_allclose(
        T_sb,
        np.eye(3) - np.array([[0, -psi, theta], [psi, 0, -phi], [-theta, phi, 0]]),
        atol=2e-4,
    )
    s_sensor = np.einsum("ij,njk,nk->ni", T_sb, A, s_eci)
    sa, sp = s_sensor[:, 0], -s_sensor[:, 2]
    e0 = 4e-3 / 7e-6
    model = (e0 + c["de"]) * sa * sp / (1 - sa**2) + c["bs"]
    resid = imef.sun - model
    assert abs(resid.mean()) < 0.2
    assert 1.35 < resid.std() < 1.65, resid.std()
    assert np.all(s_sensor[:, 2] > 0.0), "every reading has the sun in front of the sensor"
