"""The filter's calibration coordinates and their conversion to MODEL.md's.

The filter carries MODEL.md's 29-element error state (section 3) with one change of
coordinates: in the three TAM-bias slots it estimates the bias in the sensor's output axes,

    c = Sm b                      (internal)        b = Sm^-1 c        (MODEL.md, reported)

(:mod:`rocket_ads.sensors.magnetometer`: the same measurement model, ``B~ = Sm A(q) B_eci +
c``, linear in ``(m_m, c)`` jointly).  Every other state is the same in both.  Everything the
filter and smoother compute internally (``FilterResult``, the state record, ``SmoothResult``,
the relinearisation point) is in the internal coordinates; everything reported against
MODEL.md's names (``ads/calibration``, ``calibration.csv``, ``summary.json``, the analysis'
errors against the truth) goes through :func:`to_model`.

Conversion of the covariance.  With ``T = d(model) / d(internal)`` (identity except the bias
rows: ``db = Sm^-1 (dc - Gamma_m(b) dm_m)``), the first-order covariance is ``T P T^T``.  The
map is curved: ``Sm (b + db) = c + dc`` gives, exactly,

    db = Sm^-1 (dc - Gamma_m(b) dm_m - dMm db),

so the reported bias error carries the second-order term ``-Sm^-1 s`` with ``s = dMm db``.
:func:`to_model` adds its covariance (Isserlis' theorem for zero-mean Gaussian errors,
with ``P`` here the first-order ``T P T^T``):

    Cov(s_i, s_k) = sum_jl  P[M_ij, M_kl] P[b_j, b_l] + P[M_ij, b_l] P[b_j, M_kl]
    P_b += Sm^-1 Cov(s) Sm^-T          (bias block only; its cross-covariances are third
                                        moments of a Gaussian, zero)

It matters along the combinations the flight determines well (the mean of each TAM axis over
a spin is ``c`` plus the misalignment times the axial field): in MODEL.md's ``b`` their error
includes the product of two poorly known errors (axial bias and misalignment, ~10 nT early in
a flight) that the first-order covariance leaves out.  Late in a flight, when ``m_m`` and
``b`` are known, the term is negligible.  The reverse map :func:`to_internal` (for the prior,
``cal0`` and ``P0`` given in MODEL.md's coordinates) is first order, exact for the usual
``b0 = 0``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rocket_ads.estimation.state import CAL_B, CAL_MM, MM, N_STATE, B
from rocket_ads.sensors.magnetometer import gamma_m, model_bias, output_bias, sm_matrix

F64 = NDArray[np.float64]

__all__ = ["BIAS_COORDINATES", "bias_coordinates", "to_internal", "to_model", "model_sigma"]

#: What the TAM-bias slots of the filter's state hold (``"output"``: ``c = Sm b``).  Written
#: into the state record's metadata; a record without it holds MODEL.md's ``b``.
BIAS_COORDINATES = "output"


def bias_coordinates(run: object) -> str:
    """What the bias slots of a filter run hold: its ``bias_coordinates`` attribute (a state
    record says so in its metadata) or, for this package's ``FilterResult``,
    :data:`BIAS_COORDINATES`."""
    return str(getattr(run, "bias_coordinates", BIAS_COORDINATES))


# state indices of the entries (i, j) of Mm = Sm - I3 (m_m = [rxy, rxz, ryz, lmx, lmy, lmz,
# ryx, rzx, rzy] at MM.start + 0..8) and of b
_MI = MM.start + np.array([[3, 0, 1], [6, 4, 2], [7, 8, 5]])
_BI = np.arange(B.start, B.stop)


def _cal(cal: ArrayLike) -> F64:
    c = np.array(cal, dtype=np.float64)
    if c.shape[-1:] != (N_STATE - 3,):
        raise ValueError(f"calibration must have shape (..., 26), got {c.shape}")
    return c


def _cov(P: ArrayLike, lead: tuple[int, ...]) -> F64:
    p = np.asarray(P, dtype=np.float64)
    if p.shape[-2:] != (N_STATE, N_STATE):
        raise ValueError(f"covariance must have shape (..., 29, 29), got {p.shape}")
    if p.shape[:-2] != lead:
        raise ValueError(f"covariance leading shape {p.shape[:-2]} != calibration's {lead}")
    return p


def _map_bias_rows(P: F64, Tbb: F64, Tbm: F64) -> F64:
    """``T P T^T`` for ``T`` = identity except the bias rows, ``T[B, MM] = Tbm``,
    ``T[B, B] = Tbb`` (zero elsewhere in those rows)."""
    tr = lambda x: np.swapaxes(x, -1, -2)  # noqa: E731
    R = Tbb @ P[..., B, :] + Tbm @ P[..., MM, :]  # T[B, :] P, (..., 3, 29)
    out = P.copy()
    out[..., B, :] = R
    out[..., :, B] = tr(R)
    out[..., B, B] = R[..., :, MM] @ tr(Tbm) + R[..., :, B] @ tr(Tbb)
    return out


def to_internal(cal: ArrayLike, P: ArrayLike | None = None) -> tuple[F64, F64 | None]:
    """MODEL.md's calibration (and covariance) in the filter's coordinates, ``c = Sm b``.

    Args:
        cal: calibration in state order, ``(..., 26)``.
        P: its 29-state covariance ``(..., 29, 29)`` or ``None``.

    Returns:
        ``(cal_internal, P_internal)``; the covariance to first order,
        ``J P J^T`` with ``dc = Sm db + Gamma_m(b) dm_m`` (``None`` when ``P`` is).
    """
    c = _cal(cal)
    m_m, b = c[..., CAL_MM], c[..., CAL_B].copy()
    c[..., CAL_B] = output_bias(m_m, b)
    if P is None:
        return c, None
    p = _cov(P, c.shape[:-1])
    return c, _map_bias_rows(p, sm_matrix(m_m), gamma_m(b))


def to_model(
    cal: ArrayLike,
    P: ArrayLike | None = None,
    second_order: bool = True,
    coordinates: str = BIAS_COORDINATES,
) -> tuple[F64, F64 | None]:
    """The filter's calibration (and covariance) in MODEL.md's coordinates, ``b = Sm^-1 c``.

    Args:
        cal: internal calibration, ``(..., 26)``.
        P: its covariance ``(..., 29, 29)`` or ``None``.
        second_order: add the covariance of the second-order term ``Sm^-1 dMm db`` (module
            docstring); ``False`` gives the first-order ``T P T^T``.
        coordinates: what the bias slots of ``cal`` hold: ``"output"`` (``c``, this
            filter) or ``"model"`` (``b`` already: a state record written before the change;
            returned as copies).

    Returns:
        ``(cal_model, P_model)`` (``None`` when ``P`` is).

    Raises:
        ValueError: bad shapes or an unknown ``coordinates``.
    """
    if coordinates not in ("output", "model"):
        raise ValueError(f"coordinates must be 'output' or 'model', got {coordinates!r}")
    c = _cal(cal)
    if coordinates == "model":
        return c, None if P is None else _cov(P, c.shape[:-1]).copy()
    m_m = c[..., CAL_MM]
    b = model_bias(m_m, c[..., CAL_B])
    c[..., CAL_B] = b
    if P is None:
        return c, None
    p = _cov(P, c.shape[:-1])
    Si: F64 = np.asarray(np.linalg.inv(sm_matrix(m_m)), dtype=np.float64)
    out = _map_bias_rows(p, Si, -Si @ gamma_m(b))
    if second_order:
        PM = out[..., _MI[:, :, None, None], _MI[None, None, :, :]]  # (..., 3,3,3,3)
        PB = out[..., _BI[:, None], _BI[None, :]]  # (..., 3, 3)
        PMB = out[..., _MI[:, :, None], _BI[None, None, :]]  # (..., 3, 3, 3): [M_ij, b_l]
        Cs = np.einsum("...ijkl,...jl->...ik", PM, PB) + np.einsum("...ijl,...klj->...ik", PMB, PMB)
        out[..., B, B] += Si @ Cs @ np.swapaxes(Si, -1, -2)
    return c, out


def model_sigma(
    cal: ArrayLike,
    P: ArrayLike,
    rows: ArrayLike | None = None,
    chunk: int = 4096,
    coordinates: str = BIAS_COORDINATES,
) -> F64:
    """1-sigma of the 29 states in MODEL.md's coordinates at ``rows`` of a run.

    Args:
        cal: internal calibrations ``(S, 26)``;  P: covariances ``(S, 29, 29)``.
        rows: step indices (default all); the covariances are converted ``chunk`` rows at a
            time, so a long flight's converted covariance is never held whole.
        chunk: rows per conversion.
        coordinates: as :func:`to_model`.

    Returns:
        ``(len(rows), 29)``.
    """
    c = _cal(cal)
    p = np.asarray(P)
    if c.ndim != 2 or p.shape != (c.shape[0], N_STATE, N_STATE):
        raise ValueError(f"model_sigma takes (S, 26) and (S, 29, 29), got {c.shape}, {p.shape}")
    r = np.arange(c.shape[0]) if rows is None else np.asarray(rows, dtype=np.intp)
    out = np.empty((r.size, N_STATE))
    for a in range(0, r.size, chunk):
        k = r[a : a + chunk]
        _, pm = to_model(c[k], p[k], coordinates=coordinates)
        assert pm is not None
        out[a : a + chunk] = np.sqrt(np.maximum(np.diagonal(pm, axis1=-2, axis2=-1), 0.0))
    return out
