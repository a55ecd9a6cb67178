"""pipeline.DeliveryHorizon: the stamp no undelivered message can fall behind."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rocket_ads import bag_io, pipeline
from rocket_ads.simulation import load_scenario, simulate

MAX = np.iinfo(np.int64).max


def test_delivery_horizon(tmp_path: Path) -> None:
    f = simulate(load_scenario("caper", {"duration_s": 10.0}), seed=1)
    bag_io.write_flight(f, tmp_path / "b")
    topics = {"imu": "imu/data_raw", "mag": "imu/mag", "sun": "sun_sensor/centroid",
              "gps": "gps/fix"}  # fmt: skip
    h = pipeline.DeliveryHorizon(tmp_path / "b", topics)
    first = min(f.gyro_t_ns[0], f.mag_t_ns[0], f.sun_t_ns[0], f.pos_t_ns[0])
    assert h.until({}) == first - 1  # nothing delivered: before every stamp
    n = {"imu": f.gyro_t_ns.size, "mag": f.mag_t_ns.size, "sun": f.sun_t_ns.size,
         "gps": f.pos_t_ns.size}  # fmt: skip
    assert h.until(n) == MAX  # everything delivered
    # the gyro and the TAM all delivered, 3 sun readings and 40 positions
    part = {"imu": n["imu"], "mag": n["mag"], "sun": 3, "gps": 40}
    assert h.until(part) == min(f.sun_t_ns[3], f.pos_t_ns[40]) - 1
    assert h.until({**part, "sun": n["sun"]}) == f.pos_t_ns[40] - 1
    # counts beyond the topic's size are "all"
    assert h.until({k: v + 5 for k, v in n.items()}) == MAX
