"""Monte Carlo consistency runs of the MEKF and its smoother (MODEL.md section 9, P-44).

``R`` runs of one scenario differ only in their seed (gyro, TAM, DSS and field-error noise and
the initial roll).  Each run (:func:`run_nees`, one worker process each) simulates the flight,
runs the filter (:func:`rocket_ads.estimation.mekf.run_filter`) and the RTS smoother
(:func:`rocket_ads.estimation.smoother.rts_smooth`) and returns, at every gyro step from the
filter's start on, the NEES of the error state against the truth

    e_k   = x_true - x_hat = [da_k; cal_true - cal_k]        (consistency.state_error)
    eps_k = e_k^T P_k^-1 e_k                                  (on the active block of P_k)

for the a-posteriori filter estimate (``P+_k``) and the smoothed estimate (``P_{k|N}``), plus
the same for the attitude block alone (3 degrees of freedom).  :func:`monte_carlo` averages
them over the runs at each step and tests ``mean_r eps_k`` against the two-sided chi-square
interval ``chi2.ppf([a/2, 1 - a/2], R n) / R`` (:func:`consistency.nees_bounds`, ``n`` = the
number of active states: 29, or 6 for the 6-state filter).

Time alignment.  Runs start at their own first sun reading, which depends on the seed (the roll
is drawn from it).  Steps are therefore aligned by **stamp**, not by step index: all seeds of
one scenario share the gyro stamps (same start time and rate), so the common grid is the set
of gyro stamps that every run has (from the latest start to the earliest end).  If the runs'
stamps differ (a scenario file that varies the start or rate), each run's NEES is linearly
interpolated onto the gyro stamps of the first run inside the common window
(:attr:`MonteCarloResult.grid` says which was used).

Matched model.  NEES can only be inside its bounds when the filter's model is the truth model.
:func:`matched_model` gives the scenario override that switches the truth-only reference-field
error off (``field_error.enabled: false``) and the filter configuration with the sensor's
real TAM noise ``s_tam = 190 nT`` (the shipped ``config/estimator.yaml`` inflates it to 300 nT
to cover that field error, MODEL.md section 11) and without the TAM-bias random walk (the truth
bias is constant; the walk is, like the inflated ``R``, an allowance for the field error).

Truth calibration.  By default every run flies the fixed calibration of MODEL.md 10, which lies
0.3-0.9 sigma from the filter's ``cal0`` on every state (sum of ``z^2`` 8.7 against the 26 a
draw from the prior has on average).  ``prior=True`` (:class:`RunSpec`, :func:`monte_carlo`)
draws each run's truth calibration from the filter's prior instead
(:func:`prior_calibration`, a random stream of its own per seed), the textbook form of the
test (the truth is a draw from ``N(x_hat_0, P_0)``) and the test of a flight whose sensors are
as far off as the prior allows.

Measured (25 runs, seeds 101-125, the shipped filter: relinearised rows, the TAM bias as
``c = Sm b`` and the DSS predictions affine in ``m_s`` about the first pass,
:mod:`rocket_ads.estimation.coordinates`, :class:`rocket_ads.estimation.mekf.Linearisation`),
filter / smoother mean NEES against 29 (band 26.1-32.1) and share of the steps inside, with the
calibration drawn from the prior: IMEF 31.0 / 30.4 (94 % / 100 %), RICH 29.6 / 29.8 (94 % /
100 %), CAPER 29.3 / 29.1 (97 % / 100 %); on the fixed calibration: IMEF 23.0 / 28.6 (filter
10 %, below the band: conservative; smoother 100 %), RICH 28.4 / 28.0 (96 % / 100 %), CAPER
27.2 / 28.7 (80 %, below early / 100 %).  The fixed values lie well inside the prior on the
weakly observed states, so the filter is conservative until the data take over.

History (what IMEF showed before those two changes).  With the TAM bias as MODEL.md's ``b``
and the predictions at the running estimate: fixed 27.5 / 33.3 (69 % / 0 %), drawn 38.4 /
37.6 (0 % / 0 %).  The excess lay along the spin-mean combinations, ``b_z + rzx (u_x + b_x)``,
``b_y + ryx (u_x + b_x)`` (the axial field ``u_x`` through the transverse axes) and ``theta_s``
with ``de`` and ``b_s``, where the true error of the combination includes products of two
poorly known errors (``drzx db_x`` ~10 nT with the prior; ``d(de) dtheta_s`` ~1 px), which the
EKF wrote into the estimate early in the flight while the combination itself is known to 2 nT
and 0.04 px.  The TAM bias in output axes makes the TAM model linear in ``(m_m, c)``: drawn 38.4
/ 37.6 -> 35.6 / 31.7; the second-order covariance of the conversion to ``b``
(:func:`rocket_ads.estimation.coordinates.to_model`) -> 31.9 / 31.7 (59 % / 79 %); the affine
DSS predictions -> 31.0 / 30.4.  The accuracy did not change (shipped flights, seeds 1-12, 21,
43: mean errors within 0.002 deg for the coordinates, within 0.02 deg per flight for the
affine predictions, the scenario means within 0.001 deg).  The paragraphs below are the
measurements made before, with ``b`` and predictions at the running estimate.
What IMEF has that the others do not: its field is near the spin axis, so
the common roll of the attitude, the TAM roll ``(ryz - rzy)/2`` and the DSS roll ``phi_s`` is
seen only through the small coning rates (2 deg/s before 240 s) -- a nearly unobservable
direction.

Where the excess lies (:meth:`MonteCarloResult.final_step`: the NEES of the filter's error at
its last step against its own ``P+`` and against the covariance of its linearised system
rebuilt on the true trajectory, :func:`rocket_ads.analysis.baselines.final_covariance_bound`).
Rows at the running estimate (``relinearise`` off): IMEF fixed calibration 36.5 / 36.1, drawn
65.6 / 50.8 (RICH 27.2 / 27.0 and 28.6 / 28.6, CAPER 28.5 / 28.4 and 29.3 / 29.2): on the fixed
calibration the filter's covariance is the truth-linearised one and the excess is in the
estimate; drawn, about 15 of the 37 were the covariance (the EKF's spurious information, the
known inconsistency of SLAM-like problems) and 22 the estimate.  The estimate's largest
normalised errors lay along well-determined combinations (``b_y`` with ``rho_yx``, ``b_z``
with ``rho_zx``: the axial field through the transverse axes; ``theta_s`` with ``de`` and
``b_s``), about 1.5-1.7 times their sigma: linearisation errors of the mean.  Relinearised
rows (the shipped configuration; :func:`rocket_ads.estimation.pilot.first_pass_linearisation`)
take the calibration of the rows from a first pass's smoothed solution: IMEF fixed 31.8 / 36.7
-> 27.5 / 33.3, last step 33.1 / 32.9; drawn 64.8 / 65.9 -> 38.4 / 37.6, last step 37.4 /
38.0 -- the covariance is now the exact-Jacobian one in both, and what is left (4 and 8 over
29) is in the estimate.  Moving the attitude too does not help.  One Gauss-Newton step
(an iterated-smoother pass: rows, predictions and dynamics all linearised about a reference
trajectory, the error state relative to it, the numba kernel checked against a numpy twin;
not kept) made the excess larger: about the first pass's smoothed trajectory IMEF fixed 57.3 /
45.1, drawn 70.9 / 49.2; about the *true* trajectory and calibration 56.4 / 44.7, with ``lm``
and ``b_x`` 3-5 sigma off along their weakly separated direction.  On one flight (seed 101,
120 s after the start) that truth-linearised pass ends at NEES 42 against the EKF's 22, but at
12.6 (conservative) when the truth's gyro noise is switched off, while fresh TAM noise (37)
or a noiseless DSS (35) leave it high: the reference attitude carries the realised gyro
noise (IMEF's 1.4 deg/sqrt(s) roll), so gains computed there are correlated with the errors,
and the joint trajectory-and-calibration optimum an iterated smoother converges to is biased
for the calibration.  The same 25 runs with the truth's gyro noise switched off (the filter's
``Q`` unchanged, so conservative is expected): truth-linearised pass 18.7 / 18.4, rows at the
true calibration and the running attitude 37.3 / 32.2 -- a reference attitude whose errors do
not carry the flight's noise would cure the excess; none that the data can give does.  The
rows at the running estimate are the better choice for the attitude; the mixed form (the
first pass's attitude in the rows, the error state about the running estimate) diverges.
On the test module's independent synthetic flight (2 rev/s, small gyro noise) both passes are
consistent (8 runs: final NEES 24.8 EKF, 24.3 truth-linearised).
Accuracy, 25 runs: IMEF filter 0.85 -> 0.75 deg (drawn 0.95 -> 0.87),
smoother 0.42 -> 0.43 (drawn 0.48 -> 0.46); RICH and CAPER within the scatter.  Shipped
flights: CAPER seeds 1-29 smoother 0.2869 -> 0.2864 deg; IMEF seeds 1-9 filter 1.011 -> 1.039
(+-0.029), smoother 0.515 -> 0.519 (+-0.008) deg; physical gyro, field error off, IMEF seeds
1-9: filter 1.15 -> 1.04, smoother 0.420 -> 0.415 deg.  ``cal0`` in the rows instead (a true
first-estimate Jacobian) is far worse (101 / 132 on the fixed calibration: first-order wrong).
Before any of this, holding ``ryz``, ``rzy``, ``phi_s`` at MODEL.md's values while drawing the
rest lowered the drawn case's smoother NEES from 65.9 to 42.2.

Tried and not kept (rows at the running estimate; drawn calibration unless said, smoother
NEES): a second-order (Gaussian
second-order filter) TAM covariance term from the attitude, ``m_m`` and ``b`` uncertainty
(68.7: no help); the pilot's smoothed calibration as the second pass's ``cal0`` (100.6);
the sun-plane pseudo-measurement off (75.9, and 1.23 deg filter error); a TAM ``R`` inflated
3x at the start and relaxed linearly to 1x over 120 s (41.1, filter error 0.93 -> 0.84 deg, but
RICH then falls below its band: filter 21 % inside); that annealing plus a small calibration
random walk sized on IMEF's final sigmas (IMEF inside, filter 92 % / smoother 99 %, but CAPER
and RICH then fall below their bands: filter 3 % / 0 %); a walk on ``ryz``, ``rzy`` alone
(1e-4, 3e-4: 65.6, 64.9).  No single setting serves all three.

Also tried earlier, on the fixed calibration: numerics (runs redone in uT and mT agree with nT
to three decimals), the 1.4 deg/sqrt(s) roll-gyro noise (0.3 on every axis: the same), an
iterated DSS update (worse).

What the excess depends on (25 IMEF runs, relinearised rows, drawn calibration unless said,
filter / smoother).  The TAM's precision: with the truth's and the filter's TAM noise both at
50 / 190 / 600 nT the NEES is 48.3 / 42.4, 38.4 / 37.6 and 32.1 / 31.7 (51 % / 75 % of the
steps inside), and the filter's error in the first 5 s after its start 2.06, 1.65 and 1.77 deg:
a better magnetometer makes the early filter *worse* and the excess larger, the mark of the
TAM model's nonlinearity (bilinear in the attitude and ``Sm``) relative to its noise while the
calibration is still far off.  The roll gyro's noise does not matter (0.3 deg/sqrt(s) on every
axis: 38.1 / 38.3).  Not kept: the Gaussian second-order filter's *mean* term in the TAM
prediction, ``+ 1/2 Sm (P_aa - tr(P_aa) I) u + E[dMm [u x] da] + E[dMm db]`` from the running
``P`` (fixed calibration 27.5 / 33.3 -> 26.4 / 32.3, smoother 31 % inside; drawn 38.4 / 37.6 ->
40.0 / 39.3, 40.4 / 39.9 without the cross terms); a sun-plane window of 2 samples (variance
x4; fixed calibration 28.3 / 34.1, ``b_s`` then the farthest off); the first pass's smoothed
attitude in the ``m_m`` columns of the TAM rows alone (diverges, as the mixed form above).  On
the fixed calibration the smoothed errors are consistent state by state (the mean square of
``e / sigma`` summed over the states 27.8, against a NEES of 33.2 at the same step) and the
excess is in their correlations: the largest in the ``theta_s, de, b_s`` combination (1.73
against 1, mean -0.60 sigma over the runs); ``eps_z`` is 0.92 sigma off on average (spread
0.59 sigma).

Parallelism.  :class:`Runner` maps a picklable top-level function over work items: in the
calling process (``workers=1``), in ``concurrent.futures.ProcessPoolExecutor`` worker processes
(``spawn`` start method: no inherited numba/ROS state), or on a Dask cluster when a scheduler
address is given (``dask.distributed`` is imported only then; a clear
:class:`MonteCarloError` says so when it is not installed).  Results come back in item order.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numba
import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from rocket_ads.analysis.consistency import (
    ChiSquareTest,
    NEESSummary,
    fraction_within,
    nees_bounds,
    state_error,
    time_averaged_nis,
)
from rocket_ads.attitude import error_angle
from rocket_ads.estimation.coordinates import to_model
from rocket_ads.estimation.mekf import (
    FilterConfig,
    FilterInputs,
    FilterResult,
    held_rates,
    prepare_inputs,
)
from rocket_ads.estimation.pilot import filter_flight
from rocket_ads.estimation.smoother import rts_smooth
from rocket_ads.flight import FlightData
from rocket_ads.resources import config_path
from rocket_ads.simulation.scenario import Scenario, load_scenario
from rocket_ads.simulation.simulator import calibration_overrides, simulate

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
T = TypeVar("T")
U = TypeVar("U")

__all__ = [
    "FIELD_ERROR_OFF",
    "MATCHED_OVERRIDES",
    "MonteCarloError",
    "MonteCarloResult",
    "RunNEES",
    "RunSpec",
    "Runner",
    "chunked_nees",
    "matched_model",
    "monte_carlo",
    "prior_calibration",
    "prior_calibration_overrides",
    "parallel_map",
    "model_nees",
    "run_nees",
    "shipped_config",
    "truth_at_steps",
]

#: Scenario overrides that make the truth model the filter's model: no reference-field error
#: (not in the filter's model) and the gyro noise in the truth rate, not in the reading
#: (``gyro.noise_form: process``: the filter treats ``w~`` as a known input and ``eta_v`` as
#: independent of it, MODEL.md 3; with the noise in the reading the per-sample noise is in the
#: regressor ``Gamma_g(w~)`` too -- an errors-in-variables mismatch that, on IMEF, pulls
#: ``lg_y``, ``lg_z`` tens of sigma off, MODEL.md 11).
MATCHED_OVERRIDES: dict[str, object] = {
    "field_error.enabled": False,
    "gyro.noise_form": "process",
}

#: Only the field-error switch: the physical gyro (noise in the reading) with the filter's
#: other assumptions met (the report shows it beside the matched model).
FIELD_ERROR_OFF: dict[str, object] = {"field_error.enabled": False}


class MonteCarloError(RuntimeError):
    """A Monte Carlo set-up problem (missing Dask, no runs, runs without a common window)."""


# ============================================================================ configurations


def _scenario(scenario: str | Path | Scenario, overrides: dict[str, object] | None) -> Scenario:
    if isinstance(scenario, Scenario):
        if overrides:
            raise ValueError("overrides need a scenario name or path, not a Scenario object")
        return scenario
    return load_scenario(scenario, overrides)


def shipped_config(
    scenario: str | Path | Scenario | None = None,
    params_file: str | Path | None = None,
    **changes: Any,
) -> FilterConfig:
    """The filter configuration a user gets: ``config/estimator.yaml`` (or ``params_file``).

    The gyro noise density ``s_v`` is taken from the scenario's gyro (the one piece of
    preflight knowledge that differs between the standard flights: CAPER's gyros are
    0.2 deg/sqrt(s) on each axis), as ``benchmarks/filter_accuracy.py`` does.

    Args:
        scenario: scenario name, path or object (``None``: keep the file's ``s_v``).
        params_file: ROS params file (default the shipped ``config/estimator.yaml``).
        **changes: :class:`FilterConfig` fields to replace afterwards (e.g. ``s_tam=190.0``).
    """
    path = Path(params_file) if params_file is not None else config_path("estimator.yaml")
    doc = yaml.safe_load(path.read_text()) or {}
    cfg = FilterConfig.from_params(doc)
    if scenario is not None:
        sc = _scenario(scenario, None)
        cfg = cfg.with_changes(s_v=np.radians(np.asarray(sc.gyro.noise_deg_rt_s, dtype=float)))
    return cfg.with_changes(**changes) if changes else cfg


def matched_model(
    scenario: str | Path | Scenario,
    s_tam: float = 190.0,
    s_b: float = 0.0,
    s_m: float = 1e-8,
    gyro_noise: str = "process",
) -> tuple[dict[str, object], FilterConfig]:
    """Scenario overrides and filter configuration of a matched-model flight.

    Returns ``(overrides, config)``: :data:`MATCHED_OVERRIDES` (``gyro_noise="sensor"``:
    :data:`FIELD_ERROR_OFF`, the physical gyro) and :func:`shipped_config` with the sensor's
    true TAM noise ``s_tam`` (190 nT, MODEL.md section 10) instead of the inflated 300 nT, a
    TAM-bias walk ``s_b`` (default 0: the truth bias is constant) and the TAM ``m_m`` walk
    ``s_m`` on all nine states (default 1e-8, the shipped value of the five others; the
    shipped 3e-4 on ``ryz, lmy, lmz, rzy`` follows the drifting field error).  The three
    allowances of the shipped configuration exist only for the truth-only reference-field
    error, which the override switches off.  Everything else (priors, start, gates) is the
    shipped configuration.
    """
    if gyro_noise not in ("process", "sensor"):
        raise ValueError(f"gyro_noise must be 'process' or 'sensor', got {gyro_noise!r}")
    cfg = shipped_config(
        scenario, s_tam=float(s_tam), s_b=np.full(3, float(s_b)), s_m=np.full(9, float(s_m))
    )
    ov = MATCHED_OVERRIDES if gyro_noise == "process" else FIELD_ERROR_OFF
    return dict(ov), cfg


#: ``numpy.random.default_rng([seed, PRIOR_STREAM])`` draws a run's truth calibration: a stream
#: of its own, so the draw does not change the flight's noise (drawn from ``seed`` alone).
PRIOR_STREAM = 0xCA1


def prior_calibration(cfg: FilterConfig, seed: int) -> F64:
    """A truth calibration drawn from the filter's prior, ``N(cal0, diag(p0_cal))``, (26,).

    The NEES test assumes the truth is a draw from the filter's prior (MODEL.md 9): a fixed
    calibration (MODEL.md 10, 0.3-0.9 sigma of the prior on every state, sum of ``z^2`` 8.7
    against 26 expected) makes the weakly observed states look better known than the filter
    says, so the NEES sits below its band where they dominate.  Inactive states keep ``cal0``.
    """
    rng = np.random.default_rng([int(seed), PRIOR_STREAM])
    z = rng.standard_normal(26)
    return np.asarray(cfg.cal_init() + np.sqrt(cfg.p0_cal()) * z, dtype=np.float64)


def prior_calibration_overrides(cfg: FilterConfig, seed: int) -> dict[str, object]:
    """Scenario overrides that set the truth calibration to :func:`prior_calibration`
    (:func:`rocket_ads.simulation.simulator.calibration_overrides` of the draw)."""
    return calibration_overrides(prior_calibration(cfg, seed))


# ============================================================================ parallel map


def _dask_client(address: str) -> Any:
    try:
        from dask.distributed import Client  # type: ignore[import-not-found]
    except ImportError as exc:
        raise MonteCarloError(
            f"a Dask scheduler address was given ({address!r}) but dask.distributed is not "
            "installed in this environment; install it (pip install 'dask[distributed]') on this "
            "machine and the workers, or leave out --scheduler to use local worker processes"
        ) from exc
    return Client(address)


class Runner:
    """Map picklable top-level functions over items: in process, local processes or Dask.

    Use as a context manager so the worker pool (kept for several :meth:`map` calls, which
    saves the workers' start-up) is shut down::

        with Runner(workers=2) as r:
            out = r.map(run_nees, specs)

    Args:
        workers: local worker processes (default ``os.cpu_count()``); ``1`` runs in process.
        scheduler: Dask scheduler address (``"tcp://host:8786"``); overrides ``workers``.
        progress: called with a one-line message after each finished item.
    """

    def __init__(
        self,
        workers: int | None = None,
        scheduler: str | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> None:
        self.scheduler = scheduler
        self.workers = max(1, int(workers if workers is not None else (os.cpu_count() or 1)))
        self.progress = progress
        self._client: Any = None
        self._pool: Executor | None = None
        if scheduler:
            self._client = _dask_client(scheduler)

    @property
    def description(self) -> str:
        """``"dask <address>"``, ``"2 processes"`` or ``"in process"``."""
        if self._client is not None:
            return f"dask {self.scheduler}"
        return f"{self.workers} processes" if self.workers > 1 else "in process"

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Shut the worker pool (or the Dask client) down."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def _executor(self) -> Executor:
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._pool

    def _note(self, done: int, total: int, label: str) -> None:
        if self.progress is not None:
            self.progress(f"[{done}/{total}] {label}")

    def map(
        self,
        fn: Callable[[T], U],
        items: Sequence[T],
        labels: Sequence[str] | None = None,
    ) -> list[U]:
        """``[fn(x) for x in items]``, in item order, computed by the configured backend."""
        items = list(items)
        n = len(items)
        labs = list(labels) if labels is not None else [str(i) for i in range(n)]
        if n == 0:
            return []
        if self._client is not None:
            futs = self._client.map(fn, items, pure=False)
            return list(self._client.gather(futs))
        if self.workers <= 1:
            out: list[U] = []
            for i, x in enumerate(items):
                out.append(fn(x))
                self._note(i + 1, n, labs[i])
            return out
        ex = self._executor()
        futures: dict[Future[U], int] = {ex.submit(fn, x): i for i, x in enumerate(items)}
        res: list[Any] = [None] * n
        done = 0
        for f in as_completed(futures):
            i = futures[f]
            res[i] = f.result()
            done += 1
            self._note(done, n, labs[i])
        return res


def parallel_map(
    fn: Callable[[T], U],
    items: Iterable[T],
    workers: int | None = None,
    scheduler: str | None = None,
) -> list[U]:
    """One-shot :meth:`Runner.map` (a pool for this call only)."""
    with Runner(workers, scheduler) as r:
        return r.map(fn, list(items))


# ============================================================================ one run


@dataclass(frozen=True)
class RunSpec:
    """One Monte Carlo run.

    Attributes:
        scenario: scenario name (``"imef"``) or YAML path.
        seed: the run's seed.
        overrides: dotted-key scenario overrides (e.g. :data:`MATCHED_OVERRIDES`).
        config: filter configuration (default :func:`shipped_config` of the scenario).
        smoother: also run the smoother.
        prior: draw the truth calibration from the filter's prior
            (:func:`prior_calibration_overrides`, on top of ``overrides``).
    """

    scenario: str
    seed: int
    overrides: dict[str, object] = field(default_factory=dict)
    config: FilterConfig | None = None
    smoother: bool = True
    prior: bool = False


@dataclass
class RunNEES:
    """Per-step consistency figures of one run, at its gyro steps from the start on.

    Attributes:
        seed: the run's seed.
        t_ns: gyro-step stamps ``(K,)``.
        nees_filter, nees_smoother: NEES on the active states, ``(K,)`` (smoother: ``None``
            when not run).
        att_nees_filter, att_nees_smoother: NEES of the attitude block (3 dof), ``(K,)``.
        err_filter_deg, err_smoother_deg: total attitude error [deg], ``(K,)``.
        n_dof: number of active states.
        nis_tam, nis_dss: time-averaged NIS tests of the run's used readings.
        n_sun: sun readings of the flight;  n_reinit: filter re-initialisations.
        init_t_ns: the filter's (final) start;  elapsed_s: wall time of the run.
        z_rms_filter: per state, ``sqrt(mean_k (e_k / sigma_k)^2)`` of the filter from 5 s
            after its start on (``(29,)``, ~1 when consistent, 0 for inactive states): names
            the states that go off.
        z_end_filter: per state ``e / sigma`` of the filter at the last step, ``(29,)``.
        nees_end_filter: NEES of the filter at its last step (its own ``P+``).
        nees_end_truth_lin: NEES of the same error against the covariance of the filter's
            linearised system rebuilt on the true trajectory
            (:func:`rocket_ads.analysis.baselines.final_covariance_bound`): near
            ``nees_end_filter`` when the filter's covariance is the one exact Jacobians give,
            so an excess that stays is in the estimate, not in its covariance.
    """

    seed: int
    t_ns: I64
    nees_filter: F64
    nees_smoother: F64 | None
    att_nees_filter: F64
    att_nees_smoother: F64 | None
    err_filter_deg: F64
    err_smoother_deg: F64 | None
    n_dof: int
    nis_tam: ChiSquareTest | None
    nis_dss: ChiSquareTest | None
    n_sun: int
    n_reinit: int
    init_t_ns: int
    elapsed_s: float
    z_rms_filter: F64 = field(default_factory=lambda: np.zeros(0))
    z_end_filter: F64 = field(default_factory=lambda: np.zeros(0))
    nees_end_filter: float = math.nan
    nees_end_truth_lin: float = math.nan


def truth_at_steps(flight: FlightData, t_ns: ArrayLike) -> tuple[F64, F64, I64]:
    """True attitude and rate at the stamps ``t_ns`` (``(S, 4)``, ``(S, 3)``, truth index).

    The truth is given at the gyro stamps; a stamp between two of them gets the truth of the
    previous sample propagated with its rate (the truth model's own zero-order hold).

    Raises:
        ValueError: a flight without truth, or a stamp before the first truth sample.
    """
    from rocket_ads.attitude import propagate

    tr = flight.truth
    if tr is None:
        raise ValueError("flight has no truth (not simulated)")
    t = np.asarray(t_ns, dtype=np.int64)
    idx = np.searchsorted(tr.t_ns, t, side="right") - 1
    if np.any(idx < 0):
        raise ValueError("stamp before the first truth sample")
    q = tr.q[idx]
    w = tr.w[idx]
    off = t - tr.t_ns[idx]
    if np.any(off != 0):
        q = np.where((off != 0)[:, None], propagate(q, w, off * 1e-9), q)
    return np.asarray(q), np.asarray(w), idx.astype(np.int64)


@numba.njit(cache=True)
def _nees_kernel(err: F64, P: F64, rows: I64, idx: I64, out: F64) -> None:  # pragma: no cover
    """``out[i] = e^T P^-1 e`` on the states ``idx`` of ``err[i]`` and ``P[rows[i]]``.

    Jacobi-scaled Cholesky ``C = D^-1 P D^-1 = L L^T``, ``y = L^-1 (e / d)``, ``out = |y|^2``
    (as :func:`rocket_ads.analysis.consistency.nees`); ``nan`` where ``C`` is not positive
    definite or a diagonal entry is not positive.
    """
    n = idx.size
    L = np.empty((n, n))
    d = np.empty(n)
    y = np.empty(n)
    for i in range(rows.size):
        Pk = P[rows[i]]
        ok = True
        for a in range(n):
            v = Pk[idx[a], idx[a]]
            if not v > 0.0:
                ok = False
                break
            d[a] = math.sqrt(v)
        if ok:
            for a in range(n):
                for b in range(a + 1):
                    acc = Pk[idx[a], idx[b]] / (d[a] * d[b])
                    for c in range(b):
                        acc -= L[a, c] * L[b, c]
                    if a == b:
                        if not acc > 0.0:
                            ok = False
                            break
                        L[a, a] = math.sqrt(acc)
                    else:
                        L[a, b] = acc / L[b, b]
                if not ok:
                    break
        if not ok:
            out[i] = math.nan
            continue
        tot = 0.0
        for a in range(n):
            acc = err[i, idx[a]] / d[a]
            for c in range(a):
                acc -= L[a, c] * y[c]
            y[a] = acc / L[a, a]
            tot += y[a] * y[a]
        out[i] = tot


def chunked_nees(err: ArrayLike, P: ArrayLike, rows: ArrayLike, active: ArrayLike | None) -> F64:
    """NEES ``err[i]^T P[rows[i]]^-1 err[i]`` on the ``active`` states, for every ``i``.

    Same value as ``consistency.nees(err, P[rows], active)`` (the test checks it) without
    materialising ``P[rows]`` (``(K, 29, 29)``, 0.3 GB for an IMEF flight); a numba loop with
    a Jacobi-scaled Cholesky per step (~10x faster than the batched numpy form).

    Args:
        err: errors ``(K, n)``;  P: covariances ``(S, n, n)``;  rows: ``(K,)`` indices into
            ``P``;  active: boolean mask ``(n,)`` or ``None`` (all states).

    Returns:
        ``(K,)``; ``nan`` where the selected block is not positive definite.
    """
    e = np.ascontiguousarray(np.asarray(err, dtype=np.float64))
    Pm = np.asarray(P, dtype=np.float64)
    if not Pm.flags.c_contiguous:
        Pm = np.ascontiguousarray(Pm)
    r = np.ascontiguousarray(np.asarray(rows, dtype=np.int64))
    n = e.shape[-1]
    if Pm.shape[-2:] != (n, n):
        raise ValueError("P must be (S, n, n) with n = err.shape[-1]")
    idx = (
        np.arange(n, dtype=np.int64)
        if active is None
        else np.flatnonzero(np.asarray(active, dtype=bool)).astype(np.int64)
    )
    out = np.empty(r.size)
    if r.size:
        _nees_kernel(e, Pm, r, idx, out)
    return out


def model_nees(
    err: ArrayLike,
    cal: ArrayLike,
    P: ArrayLike,
    rows: ArrayLike,
    active: ArrayLike | None,
    chunk: int = 4096,
) -> tuple[F64, F64]:
    """:func:`chunked_nees` with the covariance converted to MODEL.md's coordinates first,
    and the 1-sigma of the 29 states from the same conversion.

    ``err`` is the error in MODEL.md's coordinates at ``rows`` (``(R, 29)``); ``cal`` and ``P``
    are the run's internal calibrations and covariances (``(S, 26)``, ``(S, 29, 29)``), whose
    rows ``rows`` are converted with :func:`rocket_ads.estimation.coordinates.to_model`
    (second-order covariance of the TAM bias included) ``chunk`` at a time.

    Returns:
        ``(nees (R,), sigma (R, 29))``.
    """
    e = np.asarray(err, dtype=np.float64)
    r = np.asarray(rows, dtype=np.int64)
    c = np.asarray(cal, dtype=np.float64)
    Pa = np.asarray(P)
    out = np.empty(r.size)
    sig = np.empty((r.size, Pa.shape[-1]))
    for a in range(0, r.size, chunk):
        k = r[a : a + chunk]
        _, pm = to_model(c[k], Pa[k])
        assert pm is not None
        out[a : a + chunk] = chunked_nees(e[a : a + chunk], pm, np.arange(k.size), active)
        sig[a : a + chunk] = np.sqrt(np.maximum(np.diagonal(pm, axis1=-2, axis2=-1), 0.0))
    return out, sig


def run_nees(spec: RunSpec) -> RunNEES:
    """Simulate, filter and smooth one flight; NEES against the truth (module docstring).

    A top-level function, so it can run in a worker process.
    """
    t0 = time.perf_counter()
    ov = dict(spec.overrides)
    cfg = spec.config
    if cfg is None:
        cfg = shipped_config(load_scenario(spec.scenario, ov))
    if spec.prior:
        ov.update(prior_calibration_overrides(cfg, spec.seed))
    sc = load_scenario(spec.scenario, ov)
    fl = simulate(sc, seed=spec.seed)
    inp = prepare_inputs(fl)
    res, _ = filter_flight(inp, cfg)
    tr = fl.truth
    assert tr is not None
    rows = np.flatnonzero(res.is_gyro)
    t = res.t_ns[rows]
    q_true, _, _ = truth_at_steps(fl, t)
    act = res.active
    # errors and covariances in MODEL.md's coordinates (the filter's TAM bias is c = Sm b)
    ef = state_error(q_true, tr.calibration, res.q_plus[rows], to_model(res.cal_plus[rows])[0])
    nf, sig = model_nees(ef, res.cal_plus, res.P_plus, rows, act)
    att = np.zeros(ef.shape[-1], dtype=bool)
    att[:3] = True
    af = chunked_nees(ef, res.P_plus, rows, att)  # the attitude block is the same in both
    errf = np.degrees(error_angle(q_true, res.q_plus[rows]))
    z = np.where(sig > 0.0, ef / np.where(sig > 0.0, sig, 1.0), 0.0)
    late = t >= int(res.init_t_ns) + 5_000_000_000
    z_rms = np.sqrt(np.mean(z[late] ** 2, axis=0) if late.any() else np.mean(z**2, axis=0))
    z_end = z[-1].copy()
    del sig, z
    nis_t, nis_d = _nis_tests(res)
    nees_end, nees_end_tl = _final_step_nees(fl, inp, res, cfg)
    ns = as_ = errs = None
    if spec.smoother:
        # in place: the smoothed covariance overwrites P_plus (the filter's NEES is done)
        sm = rts_smooth(res, held_rates(inp, cfg).gyro[res.gyro_index], in_place=True)
        es = state_error(q_true, tr.calibration, sm.q[rows], to_model(sm.cal[rows])[0])
        ns, _ = model_nees(es, sm.cal, sm.P, rows, act)
        as_ = chunked_nees(es, sm.P, rows, att)
        errs = np.degrees(error_angle(q_true, sm.q[rows]))
    return RunNEES(
        seed=int(spec.seed),
        t_ns=t.astype(np.int64),
        nees_filter=nf,
        nees_smoother=ns,
        att_nees_filter=af,
        att_nees_smoother=as_,
        err_filter_deg=errf,
        err_smoother_deg=errs,
        n_dof=int(np.count_nonzero(act)),
        nis_tam=nis_t,
        nis_dss=nis_d,
        n_sun=int(fl.sun_t_ns.size),
        n_reinit=int(res.n_reinit),
        init_t_ns=int(res.init_t_ns),
        elapsed_s=time.perf_counter() - t0,
        z_rms_filter=z_rms,
        z_end_filter=z_end,
        nees_end_filter=nees_end,
        nees_end_truth_lin=nees_end_tl,
    )


def _final_step_nees(
    fl: FlightData, inp: FilterInputs, res: FilterResult, cfg: FilterConfig
) -> tuple[float, float]:
    """NEES of the filter's error at its last step: with ``P+`` and with the truth-linearised P.

    The second covariance is :func:`rocket_ads.analysis.baselines.final_covariance_bound`
    (the filter's linearised system rebuilt on the true trajectory, the same prior and
    noise), the covariance a filter with exact Jacobians carries at that step.
    """
    from rocket_ads.analysis.baselines import final_covariance_bound, truth_linearisation

    assert fl.truth is not None
    k = np.array([res.t_ns.size - 1])
    q_true, _, _ = truth_at_steps(fl, res.t_ns[k])
    e = state_error(q_true, fl.truth.calibration, res.q_plus[k], to_model(res.cal_plus[k])[0])
    own = model_nees(e, res.cal_plus, res.P_plus, k, res.active)[0][0]
    P_tl = final_covariance_bound(truth_linearisation(fl, inp, res, cfg))
    tl = chunked_nees(e, P_tl[None], np.array([0]), res.active)[0]
    return float(own), float(tl)


def _nis_tests(res: FilterResult) -> tuple[ChiSquareTest | None, ChiSquareTest | None]:
    out: list[ChiSquareTest | None] = []
    for vals, used, dof in ((res.tam_nis, res.tam_used, 3), (res.dss_nis, res.dss_used, 1)):
        v = vals[used]
        v = v[np.isfinite(v)]
        out.append(time_averaged_nis(v, dof) if v.size else None)
    return out[0], out[1]


# ============================================================================ the ensemble


@dataclass
class MonteCarloResult:
    """Run-averaged NEES of a Monte Carlo set against the chi-square 95 % bounds.

    Attributes:
        scenario: scenario name;  overrides: scenario overrides of every run.
        seeds: the runs' seeds.
        t_ns: common step stamps ``(K,)``;  t_s: the same in seconds since the flight's first
            gyro sample (``nan`` when unknown).
        grid: ``"common"`` (identical stamps in every run) or ``"interpolated"``.
        filter, smoother: NEES on the active states (``n`` dof) per step, bounds, share
            inside (``smoother`` ``None`` when not run).
        attitude_filter, attitude_smoother: the same for the attitude block (3 dof).
        runs: the individual runs (per-step arrays on their own stamps).
        elapsed_s: wall time;  backend: how the runs were computed.
    """

    scenario: str
    overrides: dict[str, object]
    seeds: list[int]
    t_ns: I64
    t_s: F64
    grid: str
    filter: NEESSummary
    smoother: NEESSummary | None
    attitude_filter: NEESSummary
    attitude_smoother: NEESSummary | None
    runs: list[RunNEES]
    elapsed_s: float
    backend: str

    @property
    def n_runs(self) -> int:
        return len(self.runs)

    def nis_inside_fraction(self, sensor: str) -> float:
        """Share of the runs whose time-averaged NIS of ``sensor`` (tam, dss) is inside."""
        tests = [getattr(r, f"nis_{sensor}") for r in self.runs]
        tests = [t for t in tests if t is not None]
        return float(np.mean([t.inside for t in tests])) if tests else float("nan")

    def final_step(self, alpha: float = 0.05) -> dict[str, Any] | None:
        """Run-averaged NEES at the filter's last step, own and truth-linearised covariance.

        ``{"nees_filter", "nees_truth_linearised", "bounds", "n_dof", "n_runs"}`` (the bounds
        of a mean of ``n_runs`` chi-square ``n_dof`` draws), or ``None`` when the runs do not
        carry it.  The filter's figure minus the truth-linearised one is the part of the
        excess due to the covariance; the truth-linearised figure minus ``n_dof`` is the part
        due to the estimate (or to a model mismatch: the truth-linearised covariance uses the
        filter's own noise figures, so read it on matched-model runs).
        """
        own = np.array([r.nees_end_filter for r in self.runs], dtype=np.float64)
        tl = np.array([r.nees_end_truth_lin for r in self.runs], dtype=np.float64)
        ok = np.isfinite(own) & np.isfinite(tl)
        if not ok.any():
            return None
        n = self.runs[0].n_dof
        b = nees_bounds(int(ok.sum()), n, alpha)
        return {
            "nees_filter": float(own[ok].mean()),
            "nees_truth_linearised": float(tl[ok].mean()),
            "bounds": [float(b[0]), float(b[1])],
            "n_dof": int(n),
            "n_runs": int(ok.sum()),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-step arrays)."""

        def summ(s: NEESSummary | None) -> dict[str, Any] | None:
            return None if s is None else s.to_dict()

        sm_err = [r.err_smoother_deg for r in self.runs if r.err_smoother_deg is not None]

        return {
            "scenario": self.scenario,
            "overrides": {k: v for k, v in self.overrides.items()},
            "seeds": [int(s) for s in self.seeds],
            "n_runs": self.n_runs,
            "n_steps": int(self.t_ns.size),
            "grid": self.grid,
            "window_s": [float(self.t_s[0]), float(self.t_s[-1])] if self.t_s.size else None,
            "filter": summ(self.filter),
            "smoother": summ(self.smoother),
            "attitude_filter": summ(self.attitude_filter),
            "attitude_smoother": summ(self.attitude_smoother),
            "nis_tam_inside_fraction": self.nis_inside_fraction("tam"),
            "nis_dss_inside_fraction": self.nis_inside_fraction("dss"),
            "mean_error_filter_deg": float(np.mean([r.err_filter_deg.mean() for r in self.runs])),
            "mean_error_smoother_deg": float(np.mean([e.mean() for e in sm_err]))
            if len(sm_err) == len(self.runs)
            else None,
            "final_step": self.final_step(),
            "n_reinit": [int(r.n_reinit) for r in self.runs],
            "elapsed_s": float(self.elapsed_s),
            "backend": self.backend,
        }


def _align(runs: Sequence[RunNEES]) -> tuple[I64, str, list[NDArray[np.intp]] | None]:
    """Common stamps of the runs (see the module docstring)."""
    lo = max(int(r.t_ns[0]) for r in runs)
    hi = min(int(r.t_ns[-1]) for r in runs)
    if hi < lo:
        raise MonteCarloError("the runs have no common time window")
    cuts = [r.t_ns[(r.t_ns >= lo) & (r.t_ns <= hi)] for r in runs]
    if all(c.size == cuts[0].size and np.array_equal(c, cuts[0]) for c in cuts):
        sel = [np.flatnonzero((r.t_ns >= lo) & (r.t_ns <= hi)) for r in runs]
        return cuts[0], "common", sel
    return cuts[0], "interpolated", None


def _stack(
    runs: Sequence[RunNEES], attr: str, grid: I64, sel: list[NDArray[np.intp]] | None
) -> F64:
    rows = []
    for i, r in enumerate(runs):
        v = getattr(r, attr)
        if sel is not None:
            rows.append(v[sel[i]])
        else:
            x = (r.t_ns - grid[0]).astype(np.float64)
            rows.append(np.interp((grid - grid[0]).astype(np.float64), x, v))
    return np.vstack(rows)


def _summary(vals: F64, n_dof: int, alpha: float, min_fraction: float) -> NEESSummary:
    R = vals.shape[0]
    m = np.asarray(vals.mean(axis=0))
    b = nees_bounds(R, n_dof, alpha)
    return NEESSummary(m, b, R, n_dof, float(alpha), fraction_within(m, b), float(min_fraction))


def summarise_runs(
    runs: Sequence[RunNEES],
    scenario: str = "",
    overrides: dict[str, object] | None = None,
    alpha: float = 0.05,
    min_fraction: float = 0.9,
    t_first_ns: int | None = None,
    elapsed_s: float = float("nan"),
    backend: str = "",
) -> MonteCarloResult:
    """Align the runs' per-step NEES and test the run averages (module docstring)."""
    if not runs:
        raise MonteCarloError("no Monte Carlo runs")
    dofs = {r.n_dof for r in runs}
    if len(dofs) != 1:
        raise MonteCarloError(f"runs with different state dimensions {sorted(dofs)}")
    n = dofs.pop()
    grid, how, sel = _align(runs)
    smooth = all(r.nees_smoother is not None for r in runs)
    f = _summary(_stack(runs, "nees_filter", grid, sel), n, alpha, min_fraction)
    af = _summary(_stack(runs, "att_nees_filter", grid, sel), 3, alpha, min_fraction)
    s = as_ = None
    if smooth:
        s = _summary(_stack(runs, "nees_smoother", grid, sel), n, alpha, min_fraction)
        as_ = _summary(_stack(runs, "att_nees_smoother", grid, sel), 3, alpha, min_fraction)
    t_s = (
        (grid - int(t_first_ns)).astype(np.float64) * 1e-9
        if t_first_ns is not None
        else np.full(grid.size, math.nan)
    )
    return MonteCarloResult(
        scenario=scenario,
        overrides=dict(overrides or {}),
        seeds=[r.seed for r in runs],
        t_ns=grid,
        t_s=t_s,
        grid=how,
        filter=f,
        smoother=s,
        attitude_filter=af,
        attitude_smoother=as_,
        runs=list(runs),
        elapsed_s=float(elapsed_s),
        backend=backend,
    )


def monte_carlo(
    scenario: str,
    seeds: Sequence[int],
    *,
    overrides: dict[str, object] | None = None,
    config: FilterConfig | None = None,
    smoother: bool = True,
    prior: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    runner: Runner | None = None,
    alpha: float = 0.05,
    min_fraction: float = 0.9,
    progress: Callable[[str], None] | None = None,
) -> MonteCarloResult:
    """Monte Carlo NEES of the filter and smoother over ``len(seeds)`` runs of a scenario.

    Args:
        scenario: scenario name or YAML path.
        seeds: one run per seed.
        overrides: scenario overrides of every run (e.g. :data:`MATCHED_OVERRIDES`).
        config: filter configuration (default :func:`shipped_config`); see
            :func:`matched_model` for the matched-model pair.
        smoother: also test the smoother.
        prior: draw each run's truth calibration from the filter's prior
            (:func:`prior_calibration_overrides`; ``config`` or the shipped one).
        workers: local worker processes (default: the number of cores).
        scheduler: Dask scheduler address; the runs go to that cluster.
        runner: an existing :class:`Runner` (its pool is reused; ``workers``/``scheduler``
            are then ignored).
        alpha: significance level of the per-step interval (0.05: 95 %).
        min_fraction: verdict threshold on the share of steps inside.
        progress: one-line progress messages (local backends).

    Returns:
        :class:`MonteCarloResult`.

    Raises:
        MonteCarloError: no seeds, Dask requested but not installed, no common window.
    """
    if len(seeds) == 0:
        raise MonteCarloError("monte_carlo needs at least one seed")
    t0 = time.perf_counter()
    ov = dict(overrides or {})
    specs = [RunSpec(str(scenario), int(s), ov, config, smoother, prior) for s in seeds]
    labels = [f"{scenario} Monte Carlo seed {s}" for s in seeds]
    own = runner is None
    r = runner if runner is not None else Runner(workers, scheduler, progress)
    try:
        runs = r.map(run_nees, specs, labels)
        backend = r.description
    finally:
        if own:
            r.close()
    from rocket_ads.simulation.scenario import first_sample_ns

    t_first = first_sample_ns(load_scenario(scenario, ov))
    return summarise_runs(
        runs, str(scenario), ov, alpha, min_fraction, t_first, time.perf_counter() - t0, backend
    )
