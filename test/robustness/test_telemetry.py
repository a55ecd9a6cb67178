"""``rocket-ads import``: telemetry CSV + column map -> flight bag; clear errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rocket_ads import bag_io, cli
from rocket_ads.telemetry import TelemetryError, TelemetryMap, read_telemetry

EXAMPLE = Path("config/examples/telemetry_example.csv")
MAP = Path("config/telemetry_map.yaml")


def test_example_imports_to_the_simulated_flight(tmp_path: Path) -> None:
    from rocket_ads.simulation import load_scenario, simulate

    out = tmp_path / "bag"
    assert cli.main(["import", str(EXAMPLE), "--map", str(MAP), "--out", str(out)]) == 0
    got = bag_io.read_flight(out, required=("imu", "mag", "sun", "gps"))
    # the oracle: the same simulation (tools/make_telemetry_example.py, seed 1, 10 s)
    ref = simulate(load_scenario("caper", {"duration_s": 10.0}), seed=1)
    for a, b in ((got.gyro_t_ns, ref.gyro_t_ns), (got.mag_t_ns, ref.mag_t_ns),
                 (got.sun_t_ns, ref.sun_t_ns), (got.pos_t_ns, ref.pos_t_ns)):  # fmt: skip
        assert np.array_equal(a, b)  # exact to the nanosecond (MET + launch)
    np.testing.assert_allclose(got.gyro, ref.gyro, rtol=1e-14, atol=1e-15)  # deg/s -> rad/s
    # gauss -> nT (via tesla); to rounding of |B|: the reference field, simulated again on
    # another CPU, differs in the last bits (measured 2.6e-11 nT on a 40,000 nT field)
    np.testing.assert_allclose(got.mag, ref.mag, rtol=1e-14, atol=1e-14 * np.abs(ref.mag).max())
    np.testing.assert_allclose(got.sun, ref.sun, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.lat_deg, ref.lat_deg, rtol=1e-13)  # (same: 2e-15 rel.)
    np.testing.assert_allclose(got.alt_m, ref.alt_m, rtol=1e-13)
    assert got.truth is None


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


MAP_UTC = """
time: {column: t, base: utc}
topics:
  imu: {columns: [wx, wy, wz], unit: rad/s}
  mag: {columns: [bx, by, bz], unit: T}
  sun: {column: x, unit: px}
  gps: {columns: [la, lo, h], units: [rad, deg, km], time_column: tg}
"""


def test_units_and_utc_time_bases(tmp_path: Path) -> None:
    csv = write(tmp_path / "t.csv", "t,wx,wy,wz,bx,by,bz,x,tg,la,lo,h\n"
                "1121000000.000000001,1,2,3,1e-5,0,-2e-5,,1121000000,1.0,16,100\n"
                "2005-07-10T12:53:20.5Z,4,5,6,,,,12.5,,,,\n")  # fmt: skip
    f = read_telemetry(csv, TelemetryMap.from_dict(__import__("yaml").safe_load(MAP_UTC)))
    assert f.gyro_t_ns.tolist() == [1121000000000000001, 1121000000500000000]
    assert f.gyro.tolist() == [[1, 2, 3], [4, 5, 6]]
    np.testing.assert_allclose(f.mag, [[1e4, 0, -2e4]])
    assert f.sun_t_ns.tolist() == [1121000000500000000] and f.sun.tolist() == [12.5]
    assert f.lat_deg.tolist() == [pytest.approx(180 / math.pi)] and f.alt_m.tolist() == [1e5]


@pytest.mark.parametrize(
    ("mapping", "needle"),
    [
        (MAP_UTC.replace("[wx, wy, wz]", "[wx, wy, nope]"), "column 'nope' (topic imu) missing"),
        (MAP_UTC.replace("unit: rad/s", "unit: rpm"), "unit 'rpm' unknown (one of rad/s, deg/s)"),
        (MAP_UTC.replace(", unit: T}", "}"), "topics.mag: unit missing (one of nT"),
        (MAP_UTC.replace("units: [rad, deg, km]", "units: [rad, deg, ft]"), "unit 'ft' unknown"),
        (MAP_UTC.replace("base: utc", "base: met"), "needs time.launch_utc"),
        (MAP_UTC.replace("  sun: {column: x, unit: px}\n", ""), "required topic(s) ['sun']"),
    ],
)
def test_map_errors_are_clear(tmp_path: Path, mapping: str, needle: str,
                              capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    csv = write(tmp_path / "t.csv", "t,wx,wy,wz,bx,by,bz,x,tg,la,lo,h\n1,1,2,3,1,0,2,,1,1,16,1\n")
    mp = write(tmp_path / "m.yaml", mapping)
    out = tmp_path / "bag"
    rc = cli.main(["import", str(csv), "--map", str(mp), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and needle in err and "Traceback" not in err, err
    assert not out.exists()


def test_bad_value_names_row_and_column(tmp_path: Path) -> None:
    csv = write(tmp_path / "t.csv", "t,wx,wy,wz,bx,by,bz,x,tg,la,lo,h\n"
                "1,1,2,3,1,0,2,,1,1,16,1\n2,1,zz,3,1,0,2,,,,,\n")  # fmt: skip
    tm = TelemetryMap.from_dict(__import__("yaml").safe_load(MAP_UTC))
    with pytest.raises(TelemetryError, match="line 3"):
        read_telemetry(csv, tm)
    # the line of the file, counting comments and blank lines (what an editor shows)
    csv = write(tmp_path / "c.csv", "# exported 2026-12-18\nt,wx,wy,wz,bx,by,bz,x,tg,la,lo,h\n"
                "1,1,2,3,1,0,2,,1,1,16,1\n# gap\n\n2,1,zz,3,1,0,2,,,,,\n")  # fmt: skip
    with pytest.raises(TelemetryError, match="line 6"):
        read_telemetry(csv, tm)
    # nan stays NaN (the estimator rejects it, counted): the import does not clean data
    csv = write(tmp_path / "n.csv", "t,wx,wy,wz,bx,by,bz,x,tg,la,lo,h\n"
                "1,nan,2,3,1,0,2,4,1,1,16,1\n")  # fmt: skip
    f = read_telemetry(csv, tm)
    assert math.isnan(f.gyro[0, 0])


def test_trajectory_file(tmp_path: Path) -> None:
    from rocket_ads.telemetry import TelemetryError, read_trajectory

    good = write(tmp_path / "t.csv", "t,lat_deg,lon_deg,alt_m,extra\n"
                 "2005-07-10T12:00:01.5,69.3,16.0,1200.5,x\n"
                 "1120996800.000000001,69.2,16.1,1000.0,y\n")  # fmt: skip
    t, llh = read_trajectory(good)  # sorted; ISO 8601 and decimal epoch seconds, exact
    assert t.tolist() == [1120996800_000000001, 1120996801_500000000]
    assert llh.tolist() == [[69.2, 16.1, 1000.0], [69.3, 16.0, 1200.5]]
    cases = {
        "t,lat_deg,lon_deg\n1,2,3\n4,5,6\n": "column 'alt_m'",
        "t,lat_deg,lon_deg,alt_m\n1,2,3,4\n": "at least two",
        "t,lat_deg,lon_deg,alt_m\n1,2,3,4\n1,2,3,5\n": "more than once",
        "t,lat_deg,lon_deg,alt_m\n1,2,3,4\n2,north,3,5\n": "line 3",
    }
    for k, (text, what) in enumerate(cases.items()):
        path = write(tmp_path / f"bad{k}.csv", text)
        with pytest.raises(TelemetryError, match=what) as ei:
            read_trajectory(path)
        assert str(path) in str(ei.value)
