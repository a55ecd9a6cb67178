"""PNG plots of a postflight solution (matplotlib, Agg canvas, no display, no pyplot state).

* ``attitude.png`` — the attitude: right ascension / declination of the spin (body x) axis in
  ECI (J2000) with its ±3-sigma pointing band (filter and smoother; the truth where known), the
  1-sigma attitude errors and the calibrated body rate.
* ``attitude_error.png`` (flights with truth only) — per-axis attitude error (body axes, deg)
  of the filter and the smoother with their ±3-sigma bounds, and the total attitude error.
* ``calibration.png`` — the 26 calibration parameters grouped by sensor: filter history with
  ±3-sigma band, smoothed value with ±3-sigma, truth where known.
* ``innovations.png`` — TAM innovations (nT) and DSS innovations (px) with ±3 sqrt(S), and the
  windowed NIS of each with its chi-square 95 % bounds.

Long series are reduced for drawing, each on its own, to the extremes of 800 bins (min and
max per bin, so peaks stay visible); each figure renders in well under 2 s for 60,000 samples.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from rocket_ads.attitude import attitude_matrix
from rocket_ads.postflight.solution import PostflightSolution, nis_bounds, windowed_mean

__all__ = [
    "write_plots",
    "plot_files",
    "plot_attitude",
    "plot_attitude_error",
    "plot_calibration",
    "plot_innovations",
    "decimation_index",
    "PLOT_FILES",
]

F64 = NDArray[np.float64]
#: every plot (``attitude_error.png`` is drawn only for flights with truth: :func:`plot_files`)
PLOT_FILES = ("attitude.png", "attitude_error.png", "calibration.png", "innovations.png")
_DEG = 180.0 / np.pi
_NBINS = 800
_DPI = 90
C_FILT = "tab:blue"
C_SMOOTH = "tab:orange"
C_TRUTH = "black"
C_PRE = "tab:gray"


def decimation_index(y: Any, nbins: int = _NBINS) -> NDArray[np.int64]:
    """Sorted indices keeping the min and max of each of ``nbins`` equal bins of ``y``.

    Args:
        y: samples ``(K,)`` or ``(K, C)`` (extremes of every column are kept).
        nbins: number of bins; series shorter than ``2 nbins`` are returned whole.
    """
    y = np.asarray(y, dtype=np.float64)
    k = y.shape[0]
    if k <= 2 * nbins:
        return np.arange(k, dtype=np.int64)
    yy = y.reshape(k, -1)
    edges = np.linspace(0, k, nbins + 1).astype(np.int64)
    keep = [edges[:-1], np.full(1, k - 1)]
    seg = np.repeat(np.arange(nbins), np.diff(edges))
    for c in range(yy.shape[1]):
        col = np.where(np.isfinite(yy[:, c]), yy[:, c], 0.0)
        for red in (np.minimum, np.maximum):
            ext = red.reduceat(col, edges[:-1])
            # first index of each bin holding the extreme
            hit = np.flatnonzero(col == ext[seg])
            first = np.unique(seg[hit], return_index=True)[1]
            keep.append(hit[first])
    return np.unique(np.concatenate(keep)).astype(np.int64)


def _thin(t: Any, y: Any, nbins: int = _NBINS) -> tuple[F64, F64]:
    """``(t, y)`` reduced to the per-bin extremes of ``y`` (see :func:`decimation_index`)."""
    idx = decimation_index(y, nbins)
    return np.asarray(t)[idx], np.asarray(y)[idx]


def _scatter_index(
    nu: F64, bound: F64, accepted: NDArray[np.bool_], n_max: int = 4000
) -> NDArray[np.int64]:
    """Accepted samples to draw as points: an even subsample of at most ``n_max`` (so the
    density reads right) plus every accepted sample outside ``±bound``."""
    acc = np.flatnonzero(accepted)
    step = max(1, int(np.ceil(acc.size / n_max)))
    out = np.flatnonzero(accepted & (np.abs(nu) > bound))
    return np.union1d(acc[::step], out).astype(np.int64)


def _new_figure(w: float, h: float, **adjust: float) -> Figure:
    """A figure on its own Agg canvas with fixed margins (``subplots_adjust`` keywords;
    constrained layout would double the render time of the 26-panel figure)."""
    fig = Figure(figsize=(w, h), dpi=_DPI)
    FigureCanvasAgg(fig)
    margins = {"left": 0.08, "right": 0.98, "bottom": 0.05, "top": 0.95, "hspace": 0.12}
    margins.update(adjust)
    fig.subplots_adjust(**margins)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI)
    return path


def _t0_label(s: PostflightSolution) -> str:
    from rocket_ads.postflight.products import _iso

    return f"t - t0 [s]   (t0 = {_iso(int(s.t_ns[0]))} UTC)"


def _mark_events(ax: Axes, s: PostflightSolution) -> None:
    t_sun = s.meta.get("first_sun_t_ns")
    if t_sun is not None:
        ax.axvline(float(s.seconds(np.int64(t_sun))), color="0.4", lw=0.8, ls=":",
                   label="first sun")  # fmt: skip


def _robust_lim(*arrays: Any, q: float = 99.5, pad: float = 1.25) -> float:
    vals = [np.abs(np.asarray(a, dtype=np.float64)).ravel() for a in arrays]
    v = np.concatenate([x[np.isfinite(x)] for x in vals]) if vals else np.zeros(0)
    if v.size == 0:
        return 1.0
    lim = float(np.percentile(v, q)) * pad
    return lim if lim > 0 else 1.0


# ---------------------------------------------------------------------------- attitude
def _settled(s: PostflightSolution, t_ns: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Samples after the filter's convergence (first sun + 5 s, else after the first 10 %)."""
    t_sun = s.meta.get("first_sun_t_ns")
    if t_sun is not None:
        m = t_ns >= int(t_sun) + 5_000_000_000
    else:
        m = np.arange(t_ns.size) >= t_ns.size // 10
    return m if m.any() else np.ones(t_ns.size, dtype=bool)


def _attitude_error_axes(fig: Figure, s: PostflightSolution) -> None:
    axes = fig.subplots(4, 1, sharex=True)
    series = {}
    for which in ("filter", "smoother"):
        i_sol, ang, da = s.attitude_errors(which)
        sig = (s.sigma_filt if which == "filter" else s.sigma_smooth)[i_sol]
        series[which] = (i_sol, ang * _DEG, da * _DEG, 3.0 * sig * _DEG)
    i_sol = series["smoother"][0]
    t = s.seconds(s.t_ns[i_sol])
    settled = _settled(s, s.t_ns[i_sol])
    for ax_i, name in enumerate(("x (spin)", "y", "z")):
        ax = axes[ax_i]
        for which, c in (("filter", C_FILT), ("smoother", C_SMOOTH)):
            _, _, e, b = series[which]
            tb, bb = _thin(t, b[:, ax_i])
            ax.plot(tb, bb, color=c, lw=1.1, ls="--", label=f"{which} ±3σ")
            ax.plot(tb, -bb, color=c, lw=1.1, ls="--")
            ax.plot(*_thin(t, e[:, ax_i]), color=c, lw=0.6, alpha=0.9, label=f"{which} error")
        lim = _robust_lim(
            *(series[w][2][settled, ax_i] for w in series),
            *(series[w][3][settled, ax_i] for w in series),
        )
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"error about {name} [deg]")
        ax.set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
        ax.grid(alpha=0.3)
        _mark_events(ax, s)
    axes[0].legend(loc="upper right", fontsize=8, ncol=4)
    ax = axes[3]
    for which, c in (("filter", C_FILT), ("smoother", C_SMOOTH)):
        ang = series[which][1]
        st = ang[settled]
        lab = f"{which}: mean {np.mean(st):.3f}°, max {np.max(st):.3f}° (settled)"
        ax.plot(*_thin(t, ang), color=c, lw=0.8, label=lab)
    ax.set_ylim(0, _robust_lim(*(series[w][1][settled] for w in series), q=100.0))
    ax.set_ylabel("total error [deg]")
    ax.set_xlabel(_t0_label(s))
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    _mark_events(ax, s)
    fig.suptitle(
        "Attitude error against truth (body axes), filter and smoother with ±3σ" + _field_note(s)
    )


def _field_note(s: PostflightSolution) -> str:
    """The title's note on the bounds when they consider the reference field's error."""
    rfe = (s.meta or {}).get("reference_field_error") or {}
    if rfe.get("considered"):
        return f"\n(σ include a {float(rfe['sigma_nT']):g} nT reference-field error per ECI axis)"
    return ""


def _break_wraps(ra: F64) -> F64:
    """RA [deg] with NaN where it wraps through 0/360 (no line drawn across the plot)."""
    out = np.array(ra, dtype=np.float64)
    out[1:][np.abs(np.diff(out)) > 180.0] = np.nan
    return out


def _spin_axis_radec(q: F64) -> tuple[F64, F64]:
    """RA and Dec [deg] of the body x (spin) axis in ECI: the first row of ``A(q)``."""
    x_eci = attitude_matrix(q)[:, 0, :]
    ra = np.degrees(np.arctan2(x_eci[:, 1], x_eci[:, 0])) % 360.0
    dec = np.degrees(np.arcsin(np.clip(x_eci[:, 2], -1.0, 1.0)))
    return ra, dec


def _attitude_axes(fig: Figure, s: PostflightSolution) -> None:
    axes = fig.subplots(5, 1, sharex=True)
    t = s.seconds()
    idx = decimation_index(np.concatenate([s.sigma_filt, s.sigma_smooth], axis=1), 300)
    for which, q, sig, c in (
        ("filter", s.q_filt, s.sigma_filt, C_FILT),
        ("smoother", s.q_smooth, s.sigma_smooth, C_SMOOTH),
    ):
        ra, dec = _spin_axis_radec(q[idx])
        ra = _break_wraps(ra)
        # pointing error of the spin axis: rotations about body y and z tilt it
        perp = 3.0 * np.hypot(sig[idx, 1], sig[idx, 2]) * _DEG
        cosd = np.maximum(np.cos(np.radians(dec)), 1e-3)
        for ax, v, b in ((axes[0], ra, perp / cosd), (axes[1], dec, perp)):
            ax.plot(t[idx], v, color=c, lw=0.8, label=which)
            ax.fill_between(t[idx], v - b, v + b, color=c, alpha=0.2, lw=0, label=f"{which} ±3σ")
        for k, ls in enumerate(("-", "--", ":")):
            axes[2].semilogy(t[idx], sig[idx, k] * _DEG, color=c, ls=ls, lw=0.8,
                             label=f"{which} σ_{'xyz'[k]}")  # fmt: skip
    pre = s.pre
    if pre is not None and pre.n:  # before the start: the smoothed start carried back
        ip = decimation_index(pre.sigma, 300)
        tp = s.seconds(pre.t_ns[ip])
        ra, dec = _spin_axis_radec(pre.q[ip])
        ra = _break_wraps(ra)
        perp = 3.0 * np.hypot(pre.sigma[ip, 1], pre.sigma[ip, 2]) * _DEG
        cosd = np.maximum(np.cos(np.radians(dec)), 1e-3)
        for ax, v, b in ((axes[0], ra, perp / cosd), (axes[1], dec, perp)):
            ax.plot(tp, v, color=C_PRE, lw=0.8, label="before the start (carried back)")
            ax.fill_between(tp, v - b, v + b, color=C_PRE, alpha=0.2, lw=0)
        for k, ls in enumerate(("-", "--", ":")):
            axes[2].semilogy(tp, pre.sigma[ip, k] * _DEG, color=C_PRE, ls=ls, lw=0.8,
                             label=f"carried back σ_{'xyz'[k]}")  # fmt: skip
    if _has_truth(s):
        i_sol, q_true, _ = s.truth_at_solution()
        sel = np.unique(np.linspace(0, i_sol.size - 1, min(i_sol.size, 600)).astype(np.int64))
        ra_t, dec_t = _spin_axis_radec(q_true[sel])
        ra_t = _break_wraps(ra_t)
        for ax, v in ((axes[0], ra_t), (axes[1], dec_t)):
            ax.plot(t[i_sol[sel]], v, color=C_TRUTH, lw=0.8, ls="--", label="truth")
    ra_s, dec_s = _spin_axis_radec(s.q_smooth[idx])
    st = _settled(s, s.t_ns[idx])
    for ax, v in ((axes[0], ra_s), (axes[1], dec_s)):
        vs = v[st]
        span = max(float(np.ptp(vs)), 0.5)
        lo, hi = float(np.min(vs)) - 0.3 * span, float(np.max(vs)) + 0.3 * span
        if ax is axes[0] and span > 180.0:  # RA going round: the whole circle
            lo, hi = 0.0, 360.0
        ax.set_ylim(lo, hi)
    axes[0].set_ylabel("spin axis RA [deg]")
    axes[1].set_ylabel("spin axis Dec [deg]")
    axes[2].set_ylabel("1σ attitude [deg]")
    axes[3].plot(*_thin(t, s.w_smooth[:, 0] * _DEG), color=C_SMOOTH, lw=0.8,
                 label="ω_x (smoother)")  # fmt: skip
    axes[3].set_ylabel("spin rate [deg/s]")
    for k, c in ((1, "tab:green"), (2, "tab:purple")):
        axes[4].plot(*_thin(t, s.w_smooth[:, k] * _DEG), color=c, lw=0.8,
                     label=f"ω_{'xyz'[k]} (smoother)")  # fmt: skip
    if pre is not None and pre.n:
        tp_all = s.seconds(pre.t_ns)
        axes[3].plot(*_thin(tp_all, pre.w[:, 0] * _DEG), color=C_PRE, lw=0.8,
                     label="ω_x (before the start)")  # fmt: skip
        for k in (1, 2):
            axes[4].plot(*_thin(tp_all, pre.w[:, k] * _DEG), color=C_PRE, lw=0.8,
                         label="before the start" if k == 1 else None)  # fmt: skip
    axes[4].set_ylabel("transverse rate [deg/s]")
    axes[4].set_xlabel(_t0_label(s))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
        _mark_events(ax, s)
    fig.suptitle(
        "Attitude: spin axis in ECI (J2000) with ±3σ, 1σ errors, body rate" + _field_note(s)
    )


def _has_truth(s: PostflightSolution) -> bool:
    return bool(s.has_truth and s.truth_at_solution()[0].size)


def plot_files(s: PostflightSolution) -> tuple[str, ...]:
    """The plots drawn for ``s``: :data:`PLOT_FILES`, without ``attitude_error.png`` when the
    solution has no truth."""
    return tuple(n for n in PLOT_FILES if n != "attitude_error.png" or _has_truth(s))


def plot_attitude(s: PostflightSolution, path: Path) -> Path:
    """``attitude.png``: the attitude with its ±3-sigma bounds (truth overlaid where known)."""
    fig = _new_figure(12, 12)
    _attitude_axes(fig, s)
    return _save(fig, path)


def plot_attitude_error(s: PostflightSolution, path: Path) -> Path:
    """``attitude_error.png``: the attitude errors against the truth with ±3-sigma bounds.

    Raises:
        ValueError: the solution has no truth at its steps.
    """
    if not _has_truth(s):
        raise ValueError("plot_attitude_error: the solution has no truth")
    fig = _new_figure(12, 12)
    _attitude_error_axes(fig, s)
    return _save(fig, path)


# ---------------------------------------------------------------------------- calibration
# (group label, display unit, scale from internal units) per internal unit and group
_GROUPS: tuple[tuple[str, slice], ...] = (
    ("gyro bias", slice(0, 3)),
    ("gyro misalignment", slice(3, 6)),
    ("gyro scale factor", slice(6, 9)),
    ("TAM non-orthogonality", slice(9, 12)),
    ("TAM scale factor", slice(12, 15)),
    ("TAM misalignment", slice(15, 18)),
    ("TAM bias", slice(18, 21)),
    ("DSS misalignment", slice(21, 24)),
    ("DSS bias / focal error", slice(24, 26)),
)
_DISPLAY = {"rad/s": ("deg/s", _DEG), "rad": ("deg", _DEG), "1": ("×1e-3", 1e3),
            "nT": ("nT", 1.0), "px": ("px", 1.0)}  # fmt: skip


def plot_calibration(s: PostflightSolution, path: Path) -> Path:
    """``calibration.png``: 26 panels (9 rows by sensor group, 3 columns)."""
    fig = _new_figure(
        13, 24, left=0.07, right=0.99, bottom=0.03, top=0.965, hspace=0.45, wspace=0.25
    )
    # no sharex: 26 shared axes propagate every limit change to each other (quadratic cost)
    axes = fig.subplots(len(_GROUPS), 3, squeeze=False)
    th = s.seconds(s.cal_filt_t_ns)
    t_end = float(s.seconds()[-1])
    m = s.cal_filt_t_ns.size
    hist_settled = np.arange(m) >= m // 10
    for row, (group, sl) in enumerate(_GROUPS):
        for col in range(3):
            ax = axes[row, col]
            i = sl.start + col
            if i >= sl.stop:
                ax.set_axis_off()
                continue
            unit, k = _DISPLAY.get(s.cal_units[i], (s.cal_units[i], 1.0))
            vals: list[Any] = []
            if m:
                v, sd = s.cal_filt[:, i] * k, s.cal_filt_sigma[:, i] * k
                ax.plot(th, v, color=C_FILT, lw=0.9, label="filter")
                ax.fill_between(th, v - 3 * sd, v + 3 * sd, color=C_FILT, alpha=0.2, lw=0,
                                label="filter ±3σ")  # fmt: skip
                vals.append(v[hist_settled])
            sm, ssd = s.cal_smooth[i] * k, s.cal_smooth_sigma[i] * k
            t_span = [float(th[0]) if m else 0.0, t_end]
            ax.plot(t_span, [sm, sm], color=C_SMOOTH, lw=1.2, label="smoother")
            ax.fill_between(t_span, [sm - 3 * ssd] * 2, [sm + 3 * ssd] * 2, color=C_SMOOTH,
                            alpha=0.2, lw=0, label="smoother ±3σ")  # fmt: skip
            vals.append([sm - 3 * ssd, sm + 3 * ssd])
            if s.truth_cal is not None:
                tv = s.truth_cal[i] * k
                ax.axhline(tv, color=C_TRUTH, lw=1.0, ls="--", label="truth")
                vals.append([tv])
            v_all = np.concatenate([np.ravel(np.asarray(x, dtype=np.float64)) for x in vals])
            v_all = v_all[np.isfinite(v_all)]
            if v_all.size:
                lo, hi = float(np.min(v_all)), float(np.max(v_all))
                span = max(hi - lo, 1e-12 * max(abs(lo), abs(hi), 1.0))
                ax.set_ylim(lo - 0.2 * span, hi + 0.2 * span)
            title = f"{s.cal_names[i]} [{unit}]"
            if s.cal_constancy is not None:
                title += f"  (const. {s.cal_constancy[i]:.2f}σ)"
            # a fixed title position skips matplotlib's costly automatic title placement
            ax.set_title(title, fontsize=9, y=1.0, pad=3)
            ax.tick_params(labelsize=7)
            ax.locator_params(axis="y", nbins=4)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(group, fontsize=9)
            ax.set_xlim(0.0, t_end if t_end > 0 else 1.0)
            if row == len(_GROUPS) - 1 or (row == len(_GROUPS) - 2 and col == 2):
                ax.set_xlabel("t - t0 [s]", fontsize=8)
            else:
                ax.tick_params(labelbottom=False)
            _mark_events(ax, s)
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle(
        "Calibration: filter history ±3σ, smoothed value ±3σ, truth (dashed)" + _field_note(s)
    )
    return _save(fig, path)


# ---------------------------------------------------------------------------- innovations
def _nis_window(k: int) -> int:
    return int(min(max(10, k // 100), 500))


def plot_innovations(s: PostflightSolution, path: Path) -> Path:
    """``innovations.png``: TAM (3 panels) and DSS innovations with ±3 sqrt(S), windowed NIS."""
    fig = _new_figure(12, 13)
    axes = fig.subplots(6, 1, sharex=True)
    acc_t = np.asarray(s.tam_accepted, dtype=bool)
    acc_d = np.asarray(s.dss_accepted, dtype=bool)
    tt = s.seconds(s.tam_t_ns)
    if s.tam_t_ns.size:
        sd = np.sqrt(np.maximum(np.diagonal(s.tam_S, axis1=1, axis2=2), 0.0))
        rej = np.flatnonzero(~acc_t)
        for k in range(3):
            ax = axes[k]
            ia = _scatter_index(s.tam_nu[:, k], 3 * sd[:, k], acc_t)
            ax.plot(tt[ia], s.tam_nu[ia, k], ".", ms=1.5, color=C_FILT, label="accepted")
            if rej.size:
                ax.plot(tt[rej], s.tam_nu[rej, k], "x", ms=3, color="tab:red", label="rejected")
            tb, bb = _thin(tt, 3 * sd[:, k])
            ax.plot(tb, bb, color="k", lw=0.7, label="±3√S")
            ax.plot(tb, -bb, color="k", lw=0.7)
            lim = _robust_lim(s.tam_nu[acc_t, k], 3 * sd[:, k]) if acc_t.any() else None
            if lim:
                ax.set_ylim(-lim, lim)
            ax.set_ylabel(f"TAM ν_{'xyz'[k]} [nT]")
        axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    td = s.seconds(s.dss_t_ns)
    ax = axes[3]
    if s.dss_t_ns.size:
        sd_d = np.sqrt(np.maximum(s.dss_S, 0.0))
        ia = _scatter_index(s.dss_nu, 3 * sd_d, acc_d)
        ax.plot(td[ia], s.dss_nu[ia], ".", ms=2.5, color=C_SMOOTH, label="accepted")
        rej = np.flatnonzero(~acc_d)
        if rej.size:
            ax.plot(td[rej], s.dss_nu[rej], "x", ms=3, color="tab:red", label="rejected")
        tb, bb = _thin(td, 3 * sd_d)
        ax.plot(tb, bb, color="k", lw=0.7, label="±3√S")
        ax.plot(tb, -bb, color="k", lw=0.7)
        if acc_d.any():
            lim = _robust_lim(s.dss_nu[acc_d], 3 * sd_d)
            ax.set_ylim(-lim, lim)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    ax.set_ylabel("DSS ν [px]")
    for ax, t, nis, acc, dof, name, c in (
        (axes[4], tt, s.tam_nis(), acc_t, 3, "TAM", C_FILT),
        (axes[5], td, s.dss_nis(), acc_d, 1, "DSS", C_SMOOTH),
    ):
        ax.set_ylabel(f"{name} NIS (dof {dof})")
        if not acc.any():
            continue
        w = _nis_window(int(acc.sum()))
        mean = windowed_mean(nis[acc], w)
        n_in = np.minimum(np.arange(1, mean.size + 1), w)
        lo, hi = nis_bounds(n_in, dof)
        ta = t[acc]
        idx = decimation_index(mean)
        ax.plot(ta[idx], mean[idx], color=c, lw=0.9, label=f"NIS, mean over {w} samples")
        ax.plot(ta[idx], lo[idx], color="k", lw=0.7, ls="--", label="χ² 95 % bounds")
        ax.plot(ta[idx], hi[idx], color="k", lw=0.7, ls="--")
        ax.axhline(dof, color="0.5", lw=0.7, ls=":")
        ax.set_ylim(0, max(float(np.percentile(mean, 99.5)) * 1.2, 2.0 * dof))
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1].set_xlabel(_t0_label(s))
    for ax in axes:
        ax.grid(alpha=0.3)
        _mark_events(ax, s)
    fig.suptitle("Innovations (accepted and rejected) with ±3√S, windowed NIS with χ² bounds")
    return _save(fig, path)


# ---------------------------------------------------------------------------- all
def write_plots(
    s: PostflightSolution,
    out_dir: Path,
    progress: Callable[[float], None] | None = None,
    which: Sequence[str] | None = None,
) -> list[Path]:
    """Render the plots (default :func:`plot_files`) into ``out_dir``; returns the paths."""
    if which is None:
        which = plot_files(s)
    makers = {
        "attitude.png": plot_attitude,
        "attitude_error.png": plot_attitude_error,
        "calibration.png": plot_calibration,
        "innovations.png": plot_innovations,
    }
    out = []
    for j, name in enumerate(which):
        out.append(makers[name](s, Path(out_dir) / name))
        if progress is not None:
            progress((j + 1) / len(which))
    return out
