"""Sensor models (MODEL.md §2, §5): one file per sensor, vectorised numpy + numba kernels.

* :mod:`rocket_ads.sensors.gyro` — rate gyros: ``Gamma_g``, ``Mg``, corrected rate, inverse.
* :mod:`rocket_ads.sensors.magnetometer` — TAM: ``Sm``, ``Gamma_m``, prediction, Jacobian.
* :mod:`rocket_ads.sensors.sun_sensor` — one-axis pinhole DSS: centroid, ``T_sb``,
  visibility, prediction, Jacobian.
"""

__all__ = ["gyro", "magnetometer", "sun_sensor"]
