"""Scenario schema: loading, overrides, unknown keys, round trip, the shipped scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from rocket_ads.estimation.state import paper_truth_calibration
from rocket_ads.simulation.scenario import (
    Scenario,
    ScenarioError,
    first_sample_ns,
    launch_ns,
    load_scenario,
    parse_overrides,
    scenario_from_dict,
    scenario_to_dict,
)
from rocket_ads.simulation.simulator import truth_calibration


@pytest.mark.parametrize("name", ["rich", "imef", "caper"])
def test_shipped_scenarios_load_and_match_model_section_10(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert Path(sc.source).name == f"{name}.yaml"
    assert sc.launch.lat_deg == pytest.approx(69.2943)
    assert sc.launch.lon_deg == pytest.approx(16.02)
    assert sc.launch.elevation_deg == 85.0 and sc.launch.azimuth_deg == 0.0
    assert sc.motion.ix_over_it == 0.05
    assert sc.truth.substeps == 1
    cal = truth_calibration(sc)
    # All three use MODEL.md section 10's calibration truth (caper differs only in gyro noise).
    np.testing.assert_allclose(cal, paper_truth_calibration(), rtol=1e-12, atol=0)
    assert sc.tam.noise_nT == 190.0 and sc.dss.noise_px == 1.5
    assert sc.field_error.enabled and sc.field_error.bias_nT == [50.0, 50.0, 50.0]
    assert sc.field_error.gm_tau_s == 500.0 and sc.field_error.gm_std_nT == 0.4


def test_scenario_table_values() -> None:
    rich, imef, caper = (load_scenario(n) for n in ("rich", "imef", "caper"))
    assert rich.motion.type == "rich"
    assert rich.motion.rich.amplitude_deg_s == [1000.0, 500.0, 500.0]
    assert rich.motion.rich.frequency_hz == [4.0, 0.1, 0.15]
    for sc in (rich, imef):
        assert sc.duration_s == 300.0 and sc.rates.gyro_hz == 200.0
        assert sc.dss.sun_from_s == 65.0 and sc.launch.apogee_m == 110e3
        assert launch_ns(sc) == 1_120_996_800 * 10**9  # 2005-07-10 12:00 UTC
        assert sc.gyro.noise_deg_rt_s == [1.4, 0.3, 0.3]
    assert imef.motion.spin.t_s == [0.0, 240.0, 300.0]
    assert imef.motion.spin.rev_s == [6.0, 6.0, 4.0]
    assert imef.motion.coning.law == "exponential"
    assert imef.motion.coning.deg_s == [2.0, 2.0, 80.0]
    assert caper.duration_s == 1040.0 and caper.rates.gyro_hz == 20.0
    assert caper.dss.sun_from_s == 0.0 and caper.launch.apogee_m == 1.36e6
    assert caper.gyro.noise_deg_rt_s == [0.2, 0.2, 0.2]
    assert caper.motion.coning.law == "linear"
    assert caper.motion.spin.rev_s == [1.0, 0.5]
    # 1999-01-21 06:13:30 UTC (independent: 10612 days after 1970-01-01).
    assert launch_ns(caper) == (10612 * 86400 + 6 * 3600 + 13 * 60 + 30) * 10**9
    assert first_sample_ns(caper) - launch_ns(caper) == 181 * 10**9


def test_overrides_dotted_and_yaml_parsed() -> None:
    sc = load_scenario(
        "imef",
        parse_overrides(
            [
                "duration_s=20",
                "seed=3",
                "gyro.noise_deg_rt_s=[0.2,0.2,0.2]",
                "motion.coning.law=linear",
            ]
        ),
    )
    assert sc.duration_s == 20.0 and isinstance(sc.duration_s, float)
    assert sc.seed == 3
    assert sc.gyro.noise_deg_rt_s == [0.2, 0.2, 0.2]
    assert sc.motion.coning.law == "linear"
    # Python values pass straight through; untouched keys keep the file's values.
    sc2 = load_scenario("imef", {"rates.tam_hz": 50, "launch.utc": "2010-01-01T00:00:00Z"})
    assert sc2.rates.tam_hz == 50.0
    assert launch_ns(sc2) == 1_262_304_000 * 10**9
    assert sc2.gyro.noise_deg_rt_s == [1.4, 0.3, 0.3]
    # An unquoted ISO time (YAML datetime) is accepted too.
    sc3 = load_scenario("imef", {"launch.utc": "2010-01-01T00:00:00"})
    assert launch_ns(sc3) == 1_262_304_000 * 10**9


def test_unknown_key_in_file_names_key_and_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\ngyro:\n  noise_deg_rt: [1, 1, 1]\n")
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "gyro.noise_deg_rt" in msg and str(p) in msg
    p.write_text("name: bad\nsun_from: 3\n")
    with pytest.raises(ScenarioError, match="sun_from"):
        load_scenario(str(p))


def test_unknown_override_key_is_an_error() -> None:
    with pytest.raises(ScenarioError) as e:
        load_scenario("rich", {"gyro.nosie_deg_rt_s": "[1,1,1]"})
    assert "gyro.nosie_deg_rt_s" in str(e.value) and "rich.yaml" in str(e.value)
    with pytest.raises(ScenarioError, match="seed.x"):
        load_scenario("rich", {"seed.x": 1})
    with pytest.raises(ScenarioError, match="key=value"):
        parse_overrides(["seed"])


@pytest.mark.parametrize(
    "override, needle",
    [
        ({"gyro.bias_deg_s": "[1, 2]"}, "gyro.bias_deg_s"),
        ({"duration_s": "abc"}, "duration_s"),
        ({"seed": 1.5}, "seed"),
        ({"motion.type": "wobble"}, "motion.type"),
        ({"motion.coning.law": "cubic"}, "motion.coning.law"),
        ({"truth.substeps": 0}, "truth.substeps"),
        ({"field_error.enabled": "maybe"}, "field_error.enabled"),
        ({"motion.spin.t_s": "[0, 10]"}, "motion.spin"),
        ({"launch.utc": "not a time"}, "launch.utc"),
    ],
)
def test_bad_values_are_rejected(override: dict[str, object], needle: str) -> None:
    with pytest.raises(ScenarioError, match=needle.replace(".", r"\.")):
        load_scenario("imef", override)


def test_unknown_scenario_name() -> None:
    with pytest.raises(FileNotFoundError, match="nosuch"):
        load_scenario("nosuch")


def test_round_trip_and_json_serialisable(tmp_path: Path) -> None:
    sc = load_scenario("caper", {"initial_roll_deg": 12.5, "dss.mount_euler_deg": [0, 0, 90]})
    d = scenario_to_dict(sc)
    json.dumps(d)  # must be JSON-serialisable for bag metadata / summaries
    p = tmp_path / "copy.yaml"
    p.write_text(yaml.safe_dump(d))
    sc2 = load_scenario(p)
    d2 = scenario_to_dict(sc2)
    d.pop("source")
    d2.pop("source")
    assert d == d2
    assert scenario_from_dict(d) == scenario_from_dict(d2)


def test_defaults_only_file(tmp_path: Path) -> None:
    p = tmp_path / "minimal.yaml"
    p.write_text("name: minimal\n")
    sc = load_scenario(p)
    ref = Scenario()
    assert sc.gyro == ref.gyro and sc.launch == ref.launch and sc.dss == ref.dss
    np.testing.assert_allclose(truth_calibration(sc), paper_truth_calibration())
