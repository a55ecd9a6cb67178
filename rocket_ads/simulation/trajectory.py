"""Point-mass ballistic trajectory of the truth model (SCENARIOS.md "Common").

Model: a point mass under inverse-square gravity only (``mu = 3.986004418e14 m^3/s^2``, no
drag, no J2, no thrust phase), integrated in the inertial ``eci`` frame (J2000, see
:mod:`rocket_ads.reference.frames`):

    r'' = -mu r / |r|^3.

Initial state at the launch instant ``t = 0`` (time since launch, seconds):

* ``r0 = M(t_L) r_site``, the launch site's WGS-84 position rotated ECEF -> ``eci``
  (``M = ecef_to_eci_matrix``);
* ``v0 = v_rail u_eci + dM/dt(t_L) r_site``: the speed along the rail *relative to the ground*
  plus the site's inertial velocity due to Earth rotation (``|dM/dt r_site| = omega_E p``, about
  164 m/s at Andøya; ``dM/dt`` by a central difference of ``M`` over +-0.5 s, so it uses exactly
  the frame's GMST rate);
* ``u_eci = M(t_L) E(lat, lon) [cos el sin az, cos el cos az, sin el]``, the rail direction in
  the site's local geodetic ENU frame (azimuth from north towards east) rotated to ``eci``.

``v_rail`` is found by Brent's method so that the maximum **geodetic** altitude along the
trajectory equals the requested apogee (to well below a metre).  The flight ends at the
scenario's end or where the descending trajectory reaches ``min_alt_m``, whichever is first.

The integration is SciPy's DOP853 (``rtol = 1e-11``) with dense output, so positions at any
stamps cost one vectorised evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import OdeSolution, solve_ivp
from scipy.optimize import brentq, minimize_scalar

from rocket_ads.reference import frames

F64 = NDArray[np.float64]

__all__ = [
    "MU_EARTH",
    "Trajectory",
    "rail_direction_eci",
    "site_state_eci",
    "ballistic",
    "shaped_trajectory",
]

MU_EARTH = 3.986004418e14
"""Earth's gravitational parameter [m^3/s^2] (WGS-84 / EGM96)."""

_NS = 1_000_000_000
_RTOL = 1e-11
_ATOL = 1e-5


def _m(t_ns: ArrayLike) -> F64:
    return np.asarray(frames.ecef_to_eci_matrix(np.asarray(t_ns, dtype=np.int64)), dtype=np.float64)


def rail_direction_eci(
    launch_ns: int, lat_deg: float, lon_deg: float, elevation_deg: float, azimuth_deg: float
) -> F64:
    """Unit launch-rail direction in ``eci`` at the launch instant, shape ``(3,)``.

    ``u_enu = [cos el sin az, cos el cos az, sin el]``, ``u_eci = M(t_L) E(lat, lon) u_enu``.
    """
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    u_enu = np.array([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
    return np.asarray(_m(launch_ns) @ frames.enu_to_ecef_matrix(lat_deg, lon_deg) @ u_enu)


def rail_cross_eci(launch_ns: int, lat_deg: float, lon_deg: float, azimuth_deg: float) -> F64:
    """Horizontal unit vector to the right of the rail, ``[cos az, -sin az, 0]`` (ENU) in
    ``eci``, shape ``(3,)``; perpendicular to the rail for every elevation (the roll-zero
    body y axis of the simulator)."""
    az = np.radians(azimuth_deg)
    h_enu = np.array([np.cos(az), -np.sin(az), 0.0])
    return np.asarray(_m(launch_ns) @ frames.enu_to_ecef_matrix(lat_deg, lon_deg) @ h_enu)


def site_state_eci(launch_ns: int, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[F64, F64]:
    """Inertial position [m] and velocity [m/s] of the launch site at ``launch_ns``.

    ``r = M(t) r_ecef``, ``v = (M(t + 0.5 s) - M(t - 0.5 s)) r_ecef / 1 s`` (Earth rotation as the
    frame module defines it; the precession rate's contribution is < 1e-8 m/s).
    """
    r_ecef = frames.geodetic_to_ecef(lat_deg, lon_deg, alt_m)
    h = _NS // 2
    m0 = _m(launch_ns)
    dm = _m(launch_ns + h) - _m(launch_ns - h)
    return np.asarray(m0 @ r_ecef), np.asarray(dm @ r_ecef)


def _rhs(_t: float, y: F64) -> F64:
    r = y[:3]
    rn = np.sqrt(r @ r)
    out = np.empty(6)
    out[:3] = y[3:]
    out[3:] = -MU_EARTH / (rn * rn * rn) * r
    return out


def _apogee_event(_t: float, y: F64) -> float:
    return float(y[:3] @ y[3:])


_apogee_event.direction = -1  # type: ignore[attr-defined]


@dataclass
class Trajectory:
    """A ballistic flight in ``eci`` with dense output.

    Attributes:
        launch_ns: launch stamp [ns UTC] (the time origin of ``*_s`` attributes).
        rail_speed_mps: speed along the rail relative to the ground [m/s].
        r0_eci, v0_eci: initial inertial state, ``(3,)`` each.
        apogee_m: maximum geodetic altitude reached [m].
        apogee_s: its time since launch [s].
        end_s: end of the flight since launch [s]: the requested end or the time the
            descending trajectory reaches the minimum altitude.
        rail_eci: unit rail direction in ``eci`` at launch, ``(3,)``.
    """

    launch_ns: int
    rail_speed_mps: float
    r0_eci: F64
    v0_eci: F64
    apogee_m: float
    apogee_s: float
    end_s: float
    rail_eci: F64
    sol: OdeSolution

    def _t(self, t_ns: ArrayLike) -> F64:
        d = np.asarray(t_ns, dtype=np.int64) - np.int64(self.launch_ns)
        return np.asarray(d, dtype=np.float64) * 1e-9

    def state_eci(self, t_ns: ArrayLike) -> tuple[F64, F64]:
        """Inertial position [m] and velocity [m/s] at stamps ``(...)``, each ``(..., 3)``."""
        t = self._t(t_ns)
        y = np.asarray(self.sol(t.ravel()), dtype=np.float64).T
        return y[:, :3].reshape(t.shape + (3,)), y[:, 3:].reshape(t.shape + (3,))

    def r_eci(self, t_ns: ArrayLike) -> F64:
        """Inertial position [m] at stamps ``(...)``, shape ``(..., 3)``."""
        return self.state_eci(t_ns)[0]

    def geodetic(self, t_ns: ArrayLike) -> tuple[F64, F64, F64]:
        """WGS-84 ``(lat_deg, lon_deg, alt_m)`` at stamps ``(...)``:
        ``r_ecef = M(t)^T r_eci``."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        r = self.r_eci(t_ns)
        r_ecef = np.einsum("...ji,...j->...i", _m(t_ns), r)
        lat, lon, alt = frames.ecef_to_geodetic(r_ecef)
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)

    def altitude_s(self, t_s: ArrayLike) -> F64:
        """Geodetic altitude [m] at times since launch [s] (float)."""
        t_ns = np.int64(self.launch_ns) + np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(
            np.int64
        )
        return self.geodetic(t_ns)[2]


def _integrate(r0: F64, v0: F64, t_end: float, events: Any = None) -> Any:
    return solve_ivp(
        _rhs,
        (0.0, t_end),
        np.concatenate([r0, v0]),
        method="DOP853",
        rtol=_RTOL,
        atol=_ATOL,
        dense_output=True,
        events=events,
    )


def _max_geodetic_alt(
    launch_ns: int, sol: Any, t_event: float, t_end: float
) -> tuple[float, float]:
    """Maximum geodetic altitude near the geocentric apogee ``t_event``: (alt, time)."""

    def neg_alt(t: float) -> float:
        t_ns = np.int64(launch_ns) + np.int64(round(t * 1e9))
        r = sol.sol(t)[:3]
        r_ecef = _m(t_ns).T @ r
        return -float(frames.ecef_to_geodetic(r_ecef)[2])

    lo, hi = max(0.0, t_event - 60.0), min(t_end, t_event + 60.0)
    res = minimize_scalar(neg_alt, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    return -float(res.fun), float(res.x)


def ballistic(
    launch_ns: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    elevation_deg: float,
    azimuth_deg: float,
    rail_speed_mps: float,
    t_max_s: float | None = None,
    min_alt_m: float = 2_000.0,
) -> Trajectory:
    """Integrate the ballistic flight for a given rail speed.

    Args:
        launch_ns: launch stamp [ns UTC].
        lat_deg, lon_deg, alt_m: launch site (WGS-84 geodetic).
        elevation_deg, azimuth_deg: rail direction (local ENU, azimuth from north).
        rail_speed_mps: initial speed along the rail relative to the ground [m/s].
        t_max_s: end of the integration since launch [s]; ``None`` = until the descent reaches
            ``min_alt_m``.
        min_alt_m: the flight ends where the descending trajectory reaches this altitude.

    Returns:
        The :class:`Trajectory` (``end_s`` <= ``t_max_s``).

    Raises:
        ValueError: if the trajectory never climbs (no apogee).
    """
    r_site, v_site = site_state_eci(launch_ns, lat_deg, lon_deg, alt_m)
    u = rail_direction_eci(launch_ns, lat_deg, lon_deg, elevation_deg, azimuth_deg)
    v0 = rail_speed_mps * u + v_site
    # Time of flight guess (flat Earth, doubled for safety) when no end is given.
    g0 = MU_EARTH / float(r_site @ r_site)
    t_guess = 4.0 * max(rail_speed_mps * np.sin(np.radians(elevation_deg)), 1.0) / g0 + 60.0
    t_end = float(t_max_s) if t_max_s is not None else t_guess
    res = _integrate(r_site, v0, max(t_end, 1.0), events=_apogee_event)
    if not res.success:  # pragma: no cover - DOP853 does not fail on this problem
        raise RuntimeError(f"trajectory integration failed: {res.message}")
    te = res.t_events[0]
    t_ev = float(te[0]) if te.size else float(res.t[-1])
    sol = res.sol
    apogee, t_ap = _max_geodetic_alt(launch_ns, res, t_ev, float(res.t[-1]))
    traj = Trajectory(
        launch_ns=int(launch_ns),
        rail_speed_mps=float(rail_speed_mps),
        r0_eci=r_site,
        v0_eci=v0,
        apogee_m=apogee,
        apogee_s=t_ap,
        end_s=float(res.t[-1]),
        rail_eci=u,
        sol=sol,
    )
    # End where the descent reaches min_alt_m (first crossing after apogee).
    t_hi = float(res.t[-1])
    grid = np.arange(t_ap, t_hi, 1.0)
    if grid.size > 1:
        alt = traj.altitude_s(grid)
        below = np.nonzero(alt < min_alt_m)[0]
        if below.size:
            i = int(below[0])
            traj.end_s = float(
                brentq(
                    lambda t: float(traj.altitude_s(t)) - min_alt_m,
                    grid[i - 1],
                    grid[i],
                    xtol=1e-6,
                )
            )
    return traj


def shaped_trajectory(
    launch_ns: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    elevation_deg: float,
    azimuth_deg: float,
    apogee_m: float,
    t_max_s: float,
    min_alt_m: float = 2_000.0,
) -> Trajectory:
    """Ballistic flight whose maximum geodetic altitude is ``apogee_m``.

    The rail speed is the root of ``apogee(v) - apogee_m`` (Brent, bracket around the
    energy estimate ``v = sqrt(2 mu (1/r0 - 1/(r0 + h))) / sin(el)``); the result is then
    integrated to ``t_max_s`` (since launch) and cut at ``min_alt_m`` on the way down.

    Returns:
        The :class:`Trajectory`; ``apogee_m`` attribute within ~0.1 m of the request.
    """
    r_site, _ = site_state_eci(launch_ns, lat_deg, lon_deg, alt_m)
    r0 = float(np.sqrt(r_site @ r_site))
    h = apogee_m - alt_m
    sin_el = np.sin(np.radians(elevation_deg))
    v_est = float(np.sqrt(2.0 * MU_EARTH * (1.0 / r0 - 1.0 / (r0 + h))) / sin_el)

    def err(v: float) -> float:
        tr = ballistic(launch_ns, lat_deg, lon_deg, alt_m, elevation_deg, azimuth_deg, v)
        return tr.apogee_m - apogee_m

    lo, hi = 0.8 * v_est, 1.2 * v_est
    f_lo, f_hi = err(lo), err(hi)
    for _ in range(20):
        if f_lo < 0.0 < f_hi:
            break
        if f_lo >= 0.0:
            lo *= 0.8
            f_lo = err(lo)
        if f_hi <= 0.0:
            hi *= 1.2
            f_hi = err(hi)
    else:  # pragma: no cover
        raise ValueError(f"could not bracket the rail speed for apogee {apogee_m} m")
    v = float(brentq(err, lo, hi, xtol=1e-5, rtol=1e-13))
    return ballistic(
        launch_ns, lat_deg, lon_deg, alt_m, elevation_deg, azimuth_deg, v, t_max_s, min_alt_m
    )
