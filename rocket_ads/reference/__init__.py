"""Reference models in the ``eci`` frame (J2000/EME2000): frames, sun, IGRF field, occultation.

* :mod:`~rocket_ads.reference.time`: UTC/TT, Julian dates, valid range 1900-01-01 .. 2030-12-31.
* :mod:`~rocket_ads.reference.frames`: IAU-82 GMST, IAU-76 precession, ECEF -> ``eci``, WGS-84.
* :mod:`~rocket_ads.reference.sun`: Almanac sun rotated to J2000, Earth occultation.
* :mod:`~rocket_ads.reference.field`: IGRF-14 via ppigrf, in ENU, ECEF and ``eci``.

:class:`ReferenceModel` turns a flight's position samples (``gps/fix``) into the reference
vectors the estimator needs at arbitrary stamps.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from rocket_ads.reference.field import igrf_ecef, resolve_epoch
from rocket_ads.reference.frames import ecef_to_eci_matrix, geodetic_to_ecef
from rocket_ads.reference.sun import sun_eci as sun_eci_direct
from rocket_ads.reference.sun import sun_visible as sun_visible_direct
from rocket_ads.reference.time import as_stamps, check_range

Array = NDArray[np.float64]

__all__ = ["ReferenceModel", "EXTRAPOLATION_TOLERANCE_NS", "extension_model", "split_eval"]

#: How far outside the span of the position samples the model may be evaluated [ns] (1 s).
EXTRAPOLATION_TOLERANCE_NS = 1_000_000_000
#: Measured samples at the track's end that anchor the extension's splines.
_TAIL = 4


def extension_model(
    t_ns: NDArray[np.int64],
    lat_deg: Array,
    lon_deg: Array,
    alt_m: Array,
    extend_s: float,
    epoch: datetime | None,
    before: bool = False,
) -> ReferenceModel | None:
    """The model of a track's continuation: its last samples and the ballistic arc after
    them (:func:`rocket_ads.reference.extrapolation.ballistic_extension`, ``extend_s``
    seconds; ``before``: the arc before its first samples, and those), or ``None``
    (``extend_s <= 0``, too short a track, an arc below ground)."""
    from rocket_ads.reference.extrapolation import ballistic_extension

    te, la, lo, h = ballistic_extension(t_ns, lat_deg, lon_deg, alt_m, extend_s, before=before)
    if te.size == 0:
        return None
    k = min(_TAIL, t_ns.size)
    own = slice(0, k) if before else slice(-k, None)

    def join(arc: Any, track: Any) -> Any:
        return np.concatenate([arc, track[own]] if before else [track[own], arc])

    return ReferenceModel(
        join(te, t_ns), join(la, lat_deg), join(lo, lon_deg), join(h, alt_m), epoch=epoch
    )


def split_eval(
    t: NDArray[np.int64],
    beyond: NDArray[np.bool_] | None,
    base: Any,
    ext: Any,
    width: int,
    before: NDArray[np.bool_] | None = None,
    ext_before: Any = None,
) -> Any:
    """``base(t)``, with ``ext(t)`` where ``beyond`` (and ``ext_before(t)`` where
    ``before``): per-stamp values of width ``width`` (0: scalars)."""
    if before is not None and before.any():
        shape = t.shape + ((width,) if width else ())
        out = np.empty(shape, dtype=bool if width == 0 else np.float64)
        out[before] = ext_before(t[before])
        rest = ~before
        if rest.any():
            sub = None if beyond is None else beyond[rest]
            out[rest] = split_eval(t[rest], sub, base, ext, width)
        return out
    if beyond is None or not beyond.any():
        return base(t)
    shape = t.shape + ((width,) if width else ())
    out = np.empty(shape, dtype=bool if width == 0 else np.float64)
    out[beyond] = ext(t[beyond])
    if (~beyond).any():
        out[~beyond] = base(t[~beyond])
    return out


class ReferenceModel:
    """Sun and geomagnetic reference vectors along a flight, in ``eci`` (J2000).

    IGRF-14 is evaluated once, at the position samples, in ECEF components (one coefficient
    epoch, default the first position stamp).  At a query stamp ``t`` the ECEF field and the
    ECEF position are interpolated with a not-a-knot cubic spline in time (both are smooth in
    the Earth-fixed frame; on a 300 km-apogee ballistic track the field interpolation error is
    2e-10 nT at 10 Hz and 1e-4 nT at 0.2 Hz, the position error a few nm) and then rotated
    to ``eci`` with the exact ``M(t) = P^T R3(-GMST)`` of the stamp.  Queries may extend
    :data:`EXTRAPOLATION_TOLERANCE_NS` (1 s) beyond the first and last position stamp (spline
    extrapolation); further out they raise ``ValueError``.

    Args:
        pos_t_ns: stamps of the position samples [ns UTC], shape ``(N,)``, ``N >= 2``; they
            are sorted, and samples with a repeated stamp are dropped (the first is kept).
        lat_deg: WGS-84 geodetic latitude [deg], shape ``(N,)``.
        lon_deg: longitude [deg], shape ``(N,)`` (may cross +-180 deg: interpolation is done
            on ECEF vectors).
        alt_m: ellipsoidal height [m], shape ``(N,)``.
        epoch: IGRF coefficient epoch (naive ``datetime`` = UTC); default the first stamp.
        extend_s: continue the track this long after its last sample on the ballistic arc
            of its last seconds, and this long before its first sample on that of its first
            seconds (:mod:`rocket_ads.reference.extrapolation`; for a position track that
            ends before the sensors do, or starts after them); 0: no continuation.  Stamps
            up to the tolerance beyond the measured samples use the track's own splines,
            further ones the arcs': within the measured span nothing changes.
            ``track_start_ns`` / ``track_end_ns`` are the first / last measured stamps,
            ``t0_ns`` / ``t1_ns`` the ends of the usable span.  A gap over ``GAP_S`` (10 s)
            whose fixes before it are not ballistic and after it are is filled from the arc
            of those after it, back in time
            (:func:`rocket_ads.reference.extrapolation.gap_fill`; :attr:`gaps`).

    Raises:
        ValueError: fewer than two distinct stamps, mismatched shapes, non-finite positions,
            or stamps outside 1900-01-01 .. 2030-12-31.
    """

    def __init__(
        self,
        pos_t_ns: ArrayLike,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        epoch: datetime | None = None,
        extend_s: float = 0.0,
    ) -> None:
        t = check_range(np.ravel(as_stamps(pos_t_ns)))
        lat = np.ravel(np.asarray(lat_deg, dtype=np.float64))
        lon = np.ravel(np.asarray(lon_deg, dtype=np.float64))
        alt = np.ravel(np.asarray(alt_m, dtype=np.float64))
        if not (t.shape == lat.shape == lon.shape == alt.shape):
            raise ValueError(
                f"position arrays differ in length: t {t.shape}, lat {lat.shape}, "
                f"lon {lon.shape}, alt {alt.shape}"
            )
        if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon)) and np.all(np.isfinite(alt))):
            raise ValueError("position samples must be finite")
        order = np.argsort(t, kind="stable")
        t, lat, lon, alt = t[order], lat[order], lon[order], alt[order]
        keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)
        t, lat, lon, alt = t[keep], lat[keep], lon[keep], alt[keep]
        if t.size < 2:
            raise ValueError("ReferenceModel needs at least two position samples")
        self.epoch: datetime = resolve_epoch(t, epoch)
        #: the gaps over ``GAP_S`` in the track and how each is filled
        #: (:func:`rocket_ads.reference.extrapolation.gap_fill`; ``extend_s > 0``)
        self.gaps: list[dict[str, Any]] = []
        t_k, lat_k, lon_k, alt_k = t, lat, lon, alt
        if extend_s > 0:
            from rocket_ads.reference.extrapolation import fill_gaps

            (t_k, lat_k, lon_k, alt_k), self.gaps = fill_gaps(t, lat, lon, alt, extend_s)
        #: the spline's knots: the measured samples and the gaps' fills
        self.t_ns: NDArray[np.int64] = t_k
        #: time origin of the splines (the first measured stamp)
        self._origin_ns: int = int(t[0])
        self.t0_ns: int = int(t[0])
        self.t1_ns: int = int(t[-1])
        self.lat_deg, self.lon_deg, self.alt_m = lat_k, lon_k, alt_k
        self.r_ecef: Array = geodetic_to_ecef(lat_k, lon_k, alt_k)
        self._r_spline = CubicSpline(self._sec(t_k), self.r_ecef, axis=0)
        # IGRF is evaluated on first use of the field (positions alone do not need it)
        self._b_ecef: Array | None = None
        self._b_spline_cache: CubicSpline | None = None
        self.track_end_ns: int = self.t1_ns
        self.track_start_ns: int = self.t0_ns
        self.extension: ReferenceModel | None = (
            extension_model(t, lat, lon, alt, extend_s, self.epoch) if extend_s > 0 else None
        )
        if self.extension is not None:
            self.t1_ns = max(self.t1_ns, self.extension.t1_ns)
        #: the track's ballistic continuation before its first sample (``extend_s > 0``)
        self.start_extension: ReferenceModel | None = (
            extension_model(t, lat, lon, alt, extend_s, self.epoch, before=True)
            if extend_s > 0
            else None
        )
        if self.start_extension is not None:
            self.t0_ns = min(self.t0_ns, self.start_extension.t0_ns)

    @property
    def b_ecef(self) -> Array:
        """IGRF field at the knots (the samples and the gaps' fills), ECEF [nT], ``(L, 3)``."""
        if self._b_ecef is None:
            self._b_ecef = igrf_ecef(self.t_ns, self.lat_deg, self.lon_deg, self.alt_m, self.epoch)
        return self._b_ecef

    @property
    def _b_spline(self) -> CubicSpline:
        if self._b_spline_cache is None:
            self._b_spline_cache = CubicSpline(self._sec(self.t_ns), self.b_ecef, axis=0)
        return self._b_spline_cache

    def _sec(self, t: NDArray[np.int64]) -> Array:
        return np.asarray((t - self._origin_ns) * 1e-9, dtype=np.float64)

    def covers(self, t_ns: ArrayLike) -> NDArray[np.bool_]:
        """Which stamps the model can be evaluated at: within the usable span (the track and
        its continuation) and the 1 s tolerance (:data:`EXTRAPOLATION_TOLERANCE_NS`)."""
        t = np.asarray(t_ns, dtype=np.int64)
        lo, hi = self.t0_ns - EXTRAPOLATION_TOLERANCE_NS, self.t1_ns + EXTRAPOLATION_TOLERANCE_NS
        return np.asarray((t >= lo) & (t <= hi), dtype=bool)

    def _check(self, t_ns: ArrayLike) -> NDArray[np.int64]:
        t = check_range(t_ns)
        lo, hi = self.t0_ns - EXTRAPOLATION_TOLERANCE_NS, self.t1_ns + EXTRAPOLATION_TOLERANCE_NS
        if t.size and (t.min() < lo or t.max() > hi):
            raise ValueError(
                f"stamps {int(t.min())}..{int(t.max())} ns reach outside the position span "
                f"{self.t0_ns}..{self.t1_ns} ns by more than the 1 s tolerance"
            )
        return np.asarray(t, dtype=np.int64)

    def _beyond(self, t: NDArray[np.int64]) -> NDArray[np.bool_] | None:
        """Stamps for the extension (after the track's end and its tolerance), or None."""
        if self.extension is None:
            return None
        return np.asarray(t > self.track_end_ns + EXTRAPOLATION_TOLERANCE_NS)

    def _before(self, t: NDArray[np.int64]) -> NDArray[np.bool_] | None:
        """Stamps for the start's extension (before the track's start and its tolerance)."""
        if self.start_extension is None:
            return None
        return np.asarray(t < self.track_start_ns - EXTRAPOLATION_TOLERANCE_NS)

    def position_ecef(self, t_ns: ArrayLike) -> Array:
        """Interpolated ECEF position [m], shape ``(..., 3)`` for stamps of shape ``(...)``."""
        t = self._check(t_ns)
        ext = self.extension.position_ecef if self.extension is not None else None
        pre = self.start_extension.position_ecef if self.start_extension is not None else None
        own = lambda u: self._r_spline(self._sec(u))  # noqa: E731
        return np.asarray(split_eval(t, self._beyond(t), own, ext, 3, self._before(t), pre))

    def field_ecef(self, t_ns: ArrayLike) -> Array:
        """Interpolated IGRF field in ECEF components [nT], shape ``(..., 3)``."""
        t = self._check(t_ns)
        ext = self.extension.field_ecef if self.extension is not None else None
        pre = self.start_extension.field_ecef if self.start_extension is not None else None
        own = lambda u: self._b_spline(self._sec(u))  # noqa: E731
        return np.asarray(split_eval(t, self._beyond(t), own, ext, 3, self._before(t), pre))

    def position_eci(self, t_ns: ArrayLike) -> Array:
        """Position in ``eci`` [m], ``r_eci = M(t) r_ecef(t)``, shape ``(..., 3)``.

        Raises:
            ValueError: stamps more than 1 s outside the position span.
        """
        t = self._check(t_ns)
        return np.einsum("...ij,...j->...i", ecef_to_eci_matrix(t), self.position_ecef(t))

    def field_eci(self, t_ns: ArrayLike) -> Array:
        """IGRF field in ``eci`` [nT], ``B_eci = M(t) B_ecef(t)``, shape ``(..., 3)``.

        Raises:
            ValueError: stamps more than 1 s outside the position span.
        """
        t = self._check(t_ns)
        return np.einsum("...ij,...j->...i", ecef_to_eci_matrix(t), self.field_ecef(t))

    def sun_eci(self, t_ns: ArrayLike) -> Array:
        """Unit sun vector in ``eci``, shape ``(..., 3)`` (see :func:`..sun.sun_eci`).

        Raises:
            ValueError: stamps more than 1 s outside the position span.
        """
        return sun_eci_direct(self._check(t_ns))

    def sun_visible(self, t_ns: ArrayLike) -> NDArray[np.bool_]:
        """Whether the sun is not occulted by the WGS-84 Earth, shape ``(...)``.

        Uses the interpolated position and the Earth's mean pole of date in ``eci``
        (``M(t)[:, 2]``) as the ellipsoid axis.

        Raises:
            ValueError: stamps more than 1 s outside the position span.
        """
        t = self._check(t_ns)
        m = ecef_to_eci_matrix(t)
        r = np.einsum("...ij,...j->...i", m, self.position_ecef(t))
        return sun_visible_direct(r, sun_eci_direct(t), m[..., :, 2])
