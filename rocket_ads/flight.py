"""The flight data container shared by the simulator, bag I/O and the estimator.

Stamps are **int64 nanoseconds of UTC since the Unix epoch** (ROS ``header.stamp``), never
float seconds: at 2e9 s a float64 has 0.24 us resolution, which over 60,000 gyro steps of a
36 rad/s spin adds a random walk of about 0.1 deg.  Take intervals as integer differences,
``dt = (t_ns[k+1] - t_ns[k]) * 1e-9``.

Units are the estimator's internal ones (MODEL.md section 1): rad, rad/s, nT, pixels, and
geodetic degrees / metres for the position.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass
class Truth:
    """Truth of a simulated flight (absent for real telemetry).

    Attributes:
        t_ns: stamps of the truth samples (the gyro samples), shape ``(N,)``.
        q: true attitude (paper order ``[q1, q2, q3, q4]`` = ROS ``x, y, z, w``), ``(N, 4)``.
        w: true body rate [rad/s], ``(N, 3)`` (NaN when a bag has ``truth/attitude`` without
            ``truth/rate``).
        calibration: the 26 true calibration parameters in state order (see
            :mod:`rocket_ads.estimation.state`), internal units, ``(26,)``.
    """

    t_ns: I64
    q: F64
    w: F64
    calibration: F64


@dataclass
class FlightData:
    """Sensor inputs of one flight, as arrays (each topic with its own stamps).

    Attributes:
        gyro_t_ns: gyro stamps ``(N,)``; ``gyro``: raw rates ``w~`` [rad/s] ``(N, 3)``.
        mag_t_ns: magnetometer stamps ``(M,)``; ``mag``: raw readings ``B~`` [nT] ``(M, 3)``.
        sun_t_ns: sun-sensor stamps ``(K,)``; ``sun``: centroids ``x~c`` [px] ``(K,)``.
        pos_t_ns: position stamps ``(L,)``; ``lat_deg``, ``lon_deg`` (WGS-84 geodetic),
            ``alt_m`` (ellipsoidal) ``(L,)``.
        truth: :class:`Truth` when the flight is simulated, else ``None``.
        meta: free-form facts (scenario name, seed, source bag, ...), JSON-serialisable.
        gyro_variance: the gyro's declared per-sample noise variance per axis [rad^2/s^2]
            (the diagonal of ``sensor_msgs/Imu.angular_velocity_covariance``,
            :func:`rocket_ads.sensors.gyro.sample_variance`), ``(3,)``; ``None`` = not declared.
    """

    gyro_t_ns: I64
    gyro: F64
    mag_t_ns: I64
    mag: F64
    sun_t_ns: I64
    sun: F64
    pos_t_ns: I64
    lat_deg: F64
    lon_deg: F64
    alt_m: F64
    truth: Truth | None = None
    meta: dict[str, object] = field(default_factory=dict)
    gyro_variance: F64 | None = None

    @property
    def t0_ns(self) -> int:
        """First gyro stamp [ns]."""
        return int(self.gyro_t_ns[0])

    def seconds(self, t_ns: I64) -> F64:
        """Stamps as float seconds since the first gyro sample (exact enough for plotting)."""
        return np.asarray((np.asarray(t_ns, dtype=np.int64) - self.t0_ns), dtype=np.float64) * 1e-9
