"""PNG figures of the accuracy report (matplotlib Agg canvas, no pyplot state, no display).

The paper's figures (section VII), reproduced on this project's flights:

=========================  ==================================================================
file                       content
=========================  ==================================================================
``fig2_rich_filter``       Fig. 2: filter total attitude error, test case 1 (rich)
``fig4_imef_errors``       Fig. 4: filter and smoother total attitude error, test case 2 (IMEF)
``fig5_imef_dss``          Fig. 5: filter/smoother errors of the DSS bias ``b_s`` and scale
                           error ``de`` with their 3-sigma bounds (IMEF)
``fig6_imef_six_state``    Fig. 6: 6-state filter total attitude error (IMEF), the 29-state
                           filter for comparison
``fig8_caper_errors``      Fig. 8: filter and smoother total attitude error, test case 3 (CAPER)
``fig9_caper_tam_bias``    Fig. 9: filter errors of the three TAM biases with 3-sigma (CAPER)
``nees_<scenario>``        Monte Carlo run-averaged NEES with the chi-square 95 % bounds
``nees_<scenario>_prior``  the same, each run's truth calibration drawn from the prior
=========================  ==================================================================

Every figure is drawn from a *series* dict (already reduced for drawing; see
``rocket_ads.analysis.report``) of float arrays: ``t_s`` (s since the first gyro sample),
``err_f``/``err_s``/``err_6``/``err_g`` total attitude error [deg] of the filter, smoother,
6-state filter and gyro-only propagation, ``sig3_f``/``sig3_s`` the estimator's 3-sigma of the
total angle ``3 sqrt(trace P_att)`` [deg], ``lb3_s`` the 3-sigma truth-linearised lower bound
[deg], ``bs_err_f``, ``bs_sig_f``, ... calibration errors and 1-sigma (px, nT), ``b_err_f``
``(K, 3)``.  Total-angle curves use a logarithmic axis, as the errors span 0.05-100 deg.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "FIGURES",
    "fig_nees",
    "fig_total_error",
    "fig_calibration",
    "write_paper_figures",
]

_DPI = 90
C_F = "tab:blue"
C_S = "tab:orange"
C_6 = "tab:red"
C_G = "tab:gray"
C_LB = "tab:green"

#: Paper figure number -> (file stem, scenario).
FIGURES: dict[int, tuple[str, str]] = {
    2: ("fig2_rich_filter", "rich"),
    4: ("fig4_imef_errors", "imef"),
    5: ("fig5_imef_dss", "imef"),
    6: ("fig6_imef_six_state", "imef"),
    8: ("fig8_caper_errors", "caper"),
    9: ("fig9_caper_tam_bias", "caper"),
}

Series = Mapping[str, Any]


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=_DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.1, top=0.9, hspace=0.3)
    return fig


def _a(s: Series, key: str) -> np.ndarray:
    return np.asarray(s[key], dtype=np.float64)


def _pos(y: np.ndarray) -> np.ndarray:
    """Values for a log axis (non-positive -> nan)."""
    return np.where(y > 0, y, np.nan)


def _sun(ax: Axes, s: Series) -> None:
    t = s.get("first_sun_s")
    if t is not None and np.isfinite(t):
        ax.axvline(float(t), color="0.4", lw=0.8, ls=":", label="first sun")


def fig_total_error(
    s: Series,
    path: Path,
    title: str,
    curves: tuple[str, ...] = ("f", "s"),
    bounds: bool = True,
) -> Path:
    """Total attitude error [deg] (log axis) of the listed estimators (``f``, ``s``, ``6``, ``g``).

    With ``bounds`` the filter's/smoother's own 3-sigma and the 3-sigma lower bound are drawn
    dashed.
    """
    fig = _figure(9.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    t = _a(s, "t_s")
    lab = {"f": ("29-state filter", C_F), "s": ("smoother", C_S), "6": ("6-state filter", C_6),
           "g": ("gyro only", C_G)}  # fmt: skip
    for c in curves:
        name, col = lab[c]
        ax.plot(t, _pos(_a(s, f"err_{c}")), color=col, lw=0.8, label=f"{name} error")
        if bounds and f"sig3_{c}" in s:
            ax.plot(t, _pos(_a(s, f"sig3_{c}")), color=col, lw=0.8, ls="--",
                    label=f"{name} 3-sigma (own covariance)")  # fmt: skip
    if bounds and "lb3_s" in s:
        ax.plot(t, _pos(_a(s, "lb3_s")), color=C_LB, lw=1.0, ls="-.",
                label="3-sigma lower bound (truth-linearised smoother)")  # fmt: skip
    ax.axhline(1.0, color="0.6", lw=0.6)
    _sun(ax, s)
    ax.set_yscale("log")
    ax.set_xlabel("time since first gyro sample [s]")
    ax.set_ylabel("total attitude error [deg]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.savefig(path, dpi=_DPI)
    return path


def fig_calibration(
    s: Series,
    path: Path,
    title: str,
    panels: list[tuple[str, str, str]],
    smoother: bool,
) -> Path:
    """Calibration errors with their +-3-sigma bounds, one panel per ``(key, label, unit)``.

    ``key`` names the series ``{key}_err_f``/``{key}_sig_f`` (and ``_s`` with ``smoother``);
    a key ``"b:i"`` selects column ``i`` of ``b_err_f``/``b_sig_f``.
    """
    n = len(panels)
    fig = _figure(9.0, 2.5 * n + 0.6)
    t = _a(s, "t_s")
    for i, (key, label, unit) in enumerate(panels):
        ax = fig.add_subplot(n, 1, i + 1)
        for tag, col, name in (("f", C_F, "filter"), ("s", C_S, "smoother")):
            if tag == "s" and not smoother:
                continue
            if ":" in key:
                base, col_i = key.split(":")
                e = _a(s, f"{base}_err_{tag}")[:, int(col_i)]
                sg = _a(s, f"{base}_sig_{tag}")[:, int(col_i)]
            else:
                e = _a(s, f"{key}_err_{tag}")
                sg = _a(s, f"{key}_sig_{tag}")
            ax.plot(t, e, color=col, lw=0.9, label=f"{name} error")
            ax.plot(t, 3 * sg, color=col, lw=0.7, ls="--", label=f"{name} +-3 sigma")
            ax.plot(t, -3 * sg, color=col, lw=0.7, ls="--")
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.set_title(title, fontsize=10)
            ax.legend(fontsize=7, loc="upper right", ncol=2)
        # the first seconds after the start carry the prior's large sigma: clip the view
        vals = []
        for tag in ("f", "s") if smoother else ("f",):
            if ":" in key:
                base, col_i = key.split(":")
                vals.append(np.abs(_a(s, f"{base}_err_{tag}")[:, int(col_i)]))
                vals.append(3 * _a(s, f"{base}_sig_{tag}")[:, int(col_i)])
            else:
                vals.append(np.abs(_a(s, f"{key}_err_{tag}")))
                vals.append(3 * _a(s, f"{key}_sig_{tag}"))
        v = np.concatenate(vals)
        v = v[np.isfinite(v)]
        if v.size:
            hi = float(np.percentile(v, 97)) * 1.3
            if hi > 0:
                ax.set_ylim(-hi, hi)
    fig.axes[-1].set_xlabel("time since first gyro sample [s]")
    fig.savefig(path, dpi=_DPI)
    return path


def fig_nees(nees: Series, path: Path, title: str) -> Path:
    """Monte Carlo run-averaged NEES per step (filter, smoother) with the 95 % bounds.

    ``nees`` holds ``t_s``, ``filter``, ``smoother`` (or ``None``), ``att_filter``,
    ``att_smoother``, ``bounds`` ``(2,)``, ``att_bounds`` ``(2,)``, ``n_dof``, ``n_runs``.
    """
    fig = _figure(9.0, 6.0)
    t = _a(nees, "t_s")
    for i, (pre, dof_key, bkey) in enumerate(
        (("", "n_dof", "bounds"), ("att_", None, "att_bounds"))
    ):
        ax = fig.add_subplot(2, 1, i + 1)
        for tag, col, name in (("filter", C_F, "filter"), ("smoother", C_S, "smoother")):
            v = nees.get(pre + tag)
            if v is not None:
                ax.plot(t, _pos(np.asarray(v, dtype=float)), color=col, lw=0.8, label=name)
        lo, hi = (float(x) for x in nees[bkey])
        ax.axhline(lo, color="k", lw=0.8, ls="--", label="95 % bounds")
        ax.axhline(hi, color="k", lw=0.8, ls="--")
        dof = int(nees[dof_key]) if dof_key else 3
        ax.set_yscale("log")
        what = f"all {dof} active states" if dof_key else "attitude block (3 dof)"
        ax.set_ylabel("mean NEES")
        ax.set_title(
            f"{title}: {what}, {int(nees['n_runs'])} runs" if i == 0 else what, fontsize=10
        )
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.axes[-1].set_xlabel("time since first gyro sample [s]")
    fig.savefig(path, dpi=_DPI)
    return path


def write_paper_figures(
    series: Mapping[str, Series],
    nees: Mapping[str, Series],
    out: Path,
    nees_prior: Mapping[str, Series] | None = None,
) -> dict[str, Path]:
    """Write every figure whose scenario is present; returns ``{stem: path}``.

    Args:
        series: ``{scenario: series}`` of the figure seed of each scenario.
        nees: ``{scenario: nees series}`` of the matched-model Monte Carlo.
        out: output folder (created).
        nees_prior: the same for the Monte Carlo whose runs draw the truth calibration from
            the filter's prior (``nees_<scenario>_prior``).
    """
    out.mkdir(parents=True, exist_ok=True)
    done: dict[str, Path] = {}

    def p(stem: str) -> Path:
        return out / f"{stem}.png"

    if "rich" in series:
        stem = FIGURES[2][0]
        done[stem] = fig_total_error(
            series["rich"], p(stem), "Fig. 2 - test case 1 (rich): filter total attitude error",
            curves=("f",),
        )  # fmt: skip
    if "imef" in series:
        s = series["imef"]
        stem = FIGURES[4][0]
        done[stem] = fig_total_error(
            s, p(stem), "Fig. 4 - test case 2 (IMEF): filter and smoother total attitude error"
        )
        stem = FIGURES[5][0]
        done[stem] = fig_calibration(
            s, p(stem), "Fig. 5 - test case 2 (IMEF): sun-sensor bias and scale-factor error",
            [("bs", "b_s error", "px"), ("de", "de error", "px")], smoother=True,
        )  # fmt: skip
        stem = FIGURES[6][0]
        done[stem] = fig_total_error(
            s, p(stem), "Fig. 6 - test case 2 (IMEF): 6-state filter total attitude error",
            curves=("6", "f"), bounds=False,
        )  # fmt: skip
    if "caper" in series:
        s = series["caper"]
        stem = FIGURES[8][0]
        done[stem] = fig_total_error(
            s, p(stem), "Fig. 8 - test case 3 (CAPER): filter and smoother total attitude error"
        )
        stem = FIGURES[9][0]
        done[stem] = fig_calibration(
            s, p(stem), "Fig. 9 - test case 3 (CAPER): filter TAM-bias errors",
            [("b:0", "b_x error", "nT"), ("b:1", "b_y error", "nT"), ("b:2", "b_z error", "nT")],
            smoother=False,
        )  # fmt: skip
    for name, n in nees.items():
        stem = f"nees_{name}"
        done[stem] = fig_nees(n, p(stem), f"Monte Carlo NEES, {name} (matched model)")
    for name, n in (nees_prior or {}).items():
        stem = f"nees_{name}_prior"
        done[stem] = fig_nees(
            n, p(stem), f"Monte Carlo NEES, {name} (matched model, calibration from the prior)"
        )
    return done
