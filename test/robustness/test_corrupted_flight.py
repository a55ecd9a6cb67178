"""Random corruption never crashes the estimator or loses the record; 1 % corrupted samples
still give a smoothed solution within 10 % of the clean flight's error."""

from __future__ import annotations

import json
from pathlib import Path

import corruption as cx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("rclpy")

from rocket_ads import bag_io, cli, pipeline  # noqa: E402
from rocket_ads.estimation.validation import InputError  # noqa: E402
from rocket_ads.nodes.estimator import EstimatorError  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def caper200(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 200.0}), seed=3)
    bag = tmp_path_factory.mktemp("c200") / "clean"
    bag_io.write_flight(f, bag)
    return bag


def test_one_percent_corruption_within_ten_percent(caper200: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    counts = cx.corrupt_fraction(caper200, bad, fraction=0.01, seed=5)
    n_bad = sum(sum(v.values()) for v in counts.values())
    assert n_bad > 60  # 1 % of ~8200 gyro, TAM and sun messages
    res = {}
    for name, bag in (("clean", caper200), ("bad", bad)):
        s = cli.run_process(bag, tmp_path / f"{name}_products", plots=False)
        res[name] = s
    e_clean = res["clean"]["error_statistics"]["smoother"]["mean_deg"]
    e_bad = res["bad"]["error_statistics"]["smoother"]["mean_deg"]
    assert e_bad <= 1.10 * e_clean, (e_bad, e_clean)
    end = res["bad"]["run"]["estimator"]["end"]
    assert sum(sum(v.values()) for v in end["rejected"].values()) >= 0.5 * n_bad
    assert res["clean"]["run"]["estimator"]["end"]["rejected"] == {}


@pytest.fixture(scope="module")
def caper30(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rocket_ads.simulation import load_scenario, simulate

    f = simulate(load_scenario("caper", {"duration_s": 30.0}), seed=2)
    bag = tmp_path_factory.mktemp("c30") / "clean"
    bag_io.write_flight(f, bag)
    return bag


_flip = st.tuples(
    st.sampled_from(["/imu/data_raw", "/imu/mag", "/sun_sensor/centroid", "/gps/fix"]),
    st.floats(0.0, 1.0),  # which message (fraction of the topic)
    st.floats(0.0, 1.0),  # which byte
    st.integers(0, 7),  # which bit
)


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(_flip, min_size=1, max_size=40))
def test_random_bit_flips_never_crash(caper30: Path, tmp_path_factory: pytest.TempPathFactory,
                                      flips: list) -> None:  # fmt: skip
    d = tmp_path_factory.mktemp("flip")
    with bag_io.open_reader(caper30) as r:
        n = {name: info.count for name, info in r.topics.items()}
    plan: dict[tuple[str, int], list[tuple[float, int]]] = {}
    for topic, fm, fb, bit in flips:
        plan.setdefault((topic, min(int(fm * n[topic]), n[topic] - 1)), []).append((fb, bit))

    def ed(tp: str, mt: str, i: int, raw: bytes) -> list[tuple[int, bytes]] | None:
        if (tp, i) not in plan:
            return None
        t = cx.get_stamp(raw)
        for fb, bit in plan[(tp, i)]:
            raw = cx.flip_bit(raw, 4 + min(int(fb * (len(raw) - 4)), len(raw) - 5), bit)
        return [(t, raw)]

    bag = d / "bag"
    cx.rewrite_bag(caper30, bag, ed)
    rec = d / "rec"
    try:
        s = pipeline.estimate(bag, rec, use_topics=False, progress=lambda f: None)
        assert s["status"] == "ok"
    except (bag_io.BagError, pipeline.PipelineError, EstimatorError, InputError) as exc:
        assert str(exc)  # a clear error, not a crash
    # whatever happened, the record is closed and readable, its end says how the run ended
    with bag_io.open_reader(rec) as r:
        metas = [json.loads(r.deserialize(raw, "std_msgs/msg/String").data)
                 for _, _, raw in r.raw_messages(["/ads/record/meta"])]  # fmt: skip
    assert metas[0]["kind"] == "open" and metas[-1]["kind"] == "end"
