"""Truth-model scenarios (SCENARIOS.md): a YAML schema, loader, overrides and serialisation.

A scenario is a tree of dataclasses whose defaults are the project's common settings
(Andøya launch, elevation 85 deg, azimuth 0 deg) and the truth-model parameters of MODEL.md
section 10, in the units a person writes (deg, deg/s, deg/sqrt(s), nT, px, "e-3" as plain
numbers).  A YAML file only has to name what differs, although the shipped
``config/scenarios/*.yaml`` spell everything out so they can be copied and edited.

Loading::

    sc = load_scenario("imef", {"duration_s": 20, "gyro.noise_deg_rt_s": "[0.2, 0.2, 0.2]"})

* A bare name resolves to ``config/scenarios/<name>.yaml``
  (:func:`rocket_ads.resources.config_path`); anything with a path separator or a
  ``.yaml``/``.yml`` suffix is a path.
* Overrides use dotted keys (``gyro.noise_deg_rt_s``, ``seed``); a string value is parsed as
  YAML (``"[0.2,0.2,0.2]"`` -> list, ``"3"`` -> 3), so ``--set key=value`` pairs from a command
  line can be passed straight through :func:`parse_overrides`.
* Unknown keys -- in the file or in an override -- raise :class:`ScenarioError` naming the key
  and its origin; so do values of the wrong type or vectors of the wrong length.

Time origin: the scenario's clock ``t`` [s] starts at the first sample.  The first sample's UTC
stamp is ``launch.utc + launch.clock_offset_s`` (CAPER starts 181 s after launch); the motion
profile, ``duration_s`` and ``dss.sun_from_s`` are in that clock, the trajectory runs in time
since launch.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rocket_ads.resources import config_path

__all__ = [
    "ScenarioError",
    "Launch",
    "Rates",
    "RichMotion",
    "SpinProfile",
    "ConingProfile",
    "Motion",
    "TruthSettings",
    "GyroErrors",
    "TamErrors",
    "FieldError",
    "DssSettings",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "parse_overrides",
    "apply_overrides",
    "launch_ns",
    "first_sample_ns",
]


class ScenarioError(ValueError):
    """A scenario file or override is invalid (unknown key, wrong type, bad value)."""


def _vec(*v: float) -> Any:
    return field(default_factory=lambda: [float(x) for x in v])


@dataclass
class Launch:
    """Launch site, time and trajectory shape.

    Attributes:
        utc: launch time, ISO 8601 UTC (``"2005-07-10T12:00:00"``; a trailing ``Z`` is fine).
        lat_deg, lon_deg, alt_m: WGS-84 geodetic launch site.
        elevation_deg, azimuth_deg: launch rail direction in the site's local ENU frame
            (azimuth from north towards east).
        apogee_m: geodetic altitude of the apogee the trajectory is shaped to.
        clock_offset_s: time after launch of the first sample (CAPER: 181 s).
        min_alt_m: the flight is cut where the descending trajectory reaches this altitude.
    """

    utc: str = "2005-07-10T12:00:00"
    lat_deg: float = 69.2943
    lon_deg: float = 16.0200
    alt_m: float = 0.0
    elevation_deg: float = 85.0
    azimuth_deg: float = 0.0
    apogee_m: float = 110_000.0
    clock_offset_s: float = 0.0
    min_alt_m: float = 2_000.0


@dataclass
class Rates:
    """Sample rates [Hz].  ``tam_hz = None`` means the gyro rate (shared stamps)."""

    gyro_hz: float = 200.0
    tam_hz: float | None = None
    position_hz: float = 10.0


@dataclass
class RichMotion:
    """``w_i = A_i sin(2 pi f_i t + p_i)`` [deg/s] on body axes x, y, z (test case 1)."""

    amplitude_deg_s: list[float] = _vec(1000.0, 500.0, 500.0)
    frequency_hz: list[float] = _vec(4.0, 0.1, 0.15)
    phase_deg: list[float] = _vec(0.0, 0.0, 0.0)


@dataclass
class SpinProfile:
    """Spin rate ``wx`` [rev/s], piecewise linear through the knots, held beyond them."""

    t_s: list[float] = _vec(0.0)
    rev_s: list[float] = _vec(6.0)


@dataclass
class ConingProfile:
    """Transverse-rate magnitude ``a(t)`` [deg/s] through knots ``(t_s, deg_s)``.

    ``law``: ``constant`` (``deg_s[0]``), ``linear`` (piecewise linear) or ``exponential``
    (piecewise linear in ``log a``: exponential growth between knots).  Held beyond the end
    knots.  ``phase_deg`` is the initial direction of the transverse rate in the body y-z plane.
    """

    law: str = "constant"
    t_s: list[float] = _vec(0.0)
    deg_s: list[float] = _vec(2.0)
    phase_deg: float = 0.0


@dataclass
class Motion:
    """Truth body-rate profile: ``type`` ``rich`` (sinusoids) or ``spin_coning``.

    ``spin_coning`` is the torque-free motion of an axisymmetric prolate body:
    ``lambda = (1 - Ix/It) wx``, ``wy = a cos(int lambda dt + p)``, ``wz = -a sin(...)``.
    """

    type: str = "spin_coning"
    ix_over_it: float = 0.05
    rich: RichMotion = field(default_factory=RichMotion)
    spin: SpinProfile = field(default_factory=SpinProfile)
    coning: ConingProfile = field(default_factory=ConingProfile)


@dataclass
class TruthSettings:
    """Truth-model numerics.

    Attributes:
        substeps: rate evaluations (and propagation steps) per gyro interval; 1 = the paper's
            ``q_{k+1} = exp(1/2 Omega(w_k) dT) q_k``, more adds a realistic model mismatch.
        field_interp_hz: IGRF is evaluated on a grid of this rate and interpolated (cubic
            spline, ECI components) to the TAM stamps -- the field varies on time scales of
            tens of seconds, so at 10 Hz the interpolation error is far below 0.01 nT while
            it saves ~50 us of IGRF per sample.  ``None`` evaluates IGRF at every TAM stamp.
    """

    substeps: int = 1
    field_interp_hz: float | None = 10.0


@dataclass
class GyroErrors:
    """Gyro (IRU) truth errors, MODEL.md 2.1 / 10 (``misalignment_deg`` = ``[ex, ey, ez]``)."""

    bias_deg_s: list[float] = _vec(1.0, 0.5, 0.7)
    misalignment_deg: list[float] = _vec(0.4, 0.6, -0.6)
    scale_e3: list[float] = _vec(17.5, 8.7, 12.2)
    noise_deg_rt_s: list[float] = _vec(1.4, 0.3, 0.3)
    #: ``"sensor"``: the rate noise is in the reading, ``w~ = (I3 + Mg)^-1 (w_b + beta +
    #: eta_v)`` (MODEL.md 2.1, the physical gyro).  ``"process"``: the reading is noise free,
    #: ``w~ = (I3 + Mg)^-1 (w_nom + beta)``, and the noise drives the truth instead, ``w_b =
    #: w_nom - eta_v``: the filter's own model (MODEL.md 3, ``w~`` a known input and ``eta_v``
    #: independent of it), used for matched-model consistency runs.
    noise_form: str = "sensor"
    #: what the reading measures: ``"instantaneous"`` (the body rate at the stamp, as the paper
    #: simulates) or ``"mean"`` (the mean body rate over the interval that ends at the stamp,
    #: a delta-angle IMU; with ``truth.substeps`` n the mean of the truth's n sub-step rates;
    #: the first sample reads its own rate).  ``FilterConfig.gyro_sample`` is the filter's
    #: side: ``hold`` matches ``instantaneous`` with ``substeps: 1``.
    sampling: str = "instantaneous"


@dataclass
class TamErrors:
    """Magnetometer truth errors, MODEL.md 2.2 / 10.

    ``misalignment_deg`` = ``[rxy, rxz, ryz, ryx, rzx, rzy]`` (as radians in ``Sm``).
    """

    misalignment_deg: list[float] = _vec(1.0, 1.3, 1.5, 0.8, 1.0, 1.2)
    scale_e3: list[float] = _vec(3.0, 2.5, 3.5)
    bias_nT: list[float] = _vec(100.0, 130.0, 150.0)
    noise_nT: float = 190.0


@dataclass
class FieldError:
    """Truth-only reference-field error (MODEL.md 10), added to IGRF on each ECI axis.

    ``bias_nT`` plus a discrete first-order Gauss-Markov process at the gyro rate,
    ``x_{k+1} = exp(-dT/gm_tau_s) x_k + w_k``, ``std(w_k) = gm_std_nT``, ``x_0 = 0``.
    """

    enabled: bool = True
    bias_nT: list[float] = _vec(50.0, 50.0, 50.0)
    gm_tau_s: float = 500.0
    gm_std_nT: float = 0.4


@dataclass
class DssSettings:
    """Sun sensor truth errors, mounting and availability, MODEL.md 2.3 / 10.

    Attributes:
        misalignment_deg: ``[phi_s, theta_s, psi_s]`` (applied with the exact 1-2-3 matrix).
        bias_px, scale_error_px, noise_px: ``bs``, ``de``, ``s_DSS``.
        mount_euler_deg: nominal mounting ``T0`` (sensor <- body) as 1-2-3 Euler angles
            ``[phi0, theta0, psi0]`` in the same convention as the misalignment:
            ``T0 = (R3(psi0) R2(theta0) R1(phi0))^T`` =
            ``Rotation.from_euler("xyz", angles).as_matrix().T``.  Zero = boresight on body +z.
        sun_from_s: nose-cone ejection: no readings before this time (scenario clock).
        plane_margin_deg: added to half a sample's rotation to form the plane tolerance of
            the visibility test.
    """

    misalignment_deg: list[float] = _vec(0.7, -0.7, 0.5)
    bias_px: float = 3.0
    scale_error_px: float = -28.6
    noise_px: float = 1.5
    mount_euler_deg: list[float] = _vec(0.0, 0.0, 0.0)
    sun_from_s: float = 65.0
    plane_margin_deg: float = 0.1


@dataclass
class Scenario:
    """One truth-model flight (SCENARIOS.md).  See the module docstring for the clock.

    Attributes:
        name: scenario name (recorded in the bag metadata).
        description: free text.
        seed: seed of every random draw (initial roll, noises, field error).
        duration_s: requested flight length from the first sample (cut earlier if the
            trajectory reaches ``launch.min_alt_m``).
        initial_roll_deg: roll about the rail direction at the first sample; ``None`` draws it
            uniformly from the seed.
        source: the file the scenario was loaded from (filled in by :func:`load_scenario`).
    """

    name: str = "custom"
    description: str = ""
    seed: int = 1
    duration_s: float = 300.0
    initial_roll_deg: float | None = None
    launch: Launch = field(default_factory=Launch)
    rates: Rates = field(default_factory=Rates)
    motion: Motion = field(default_factory=Motion)
    truth: TruthSettings = field(default_factory=TruthSettings)
    gyro: GyroErrors = field(default_factory=GyroErrors)
    tam: TamErrors = field(default_factory=TamErrors)
    field_error: FieldError = field(default_factory=FieldError)
    dss: DssSettings = field(default_factory=DssSettings)
    source: str = ""

    def validate(self) -> None:
        """Check value ranges and vector lengths.

        Raises:
            ScenarioError: naming the offending key.
        """
        _validate(self)


# --------------------------------------------------------------------------------------------
# dict <-> dataclass
# --------------------------------------------------------------------------------------------

_VEC_LEN: dict[str, int] = {
    "motion.rich.amplitude_deg_s": 3,
    "motion.rich.frequency_hz": 3,
    "motion.rich.phase_deg": 3,
    "gyro.bias_deg_s": 3,
    "gyro.misalignment_deg": 3,
    "gyro.scale_e3": 3,
    "gyro.noise_deg_rt_s": 3,
    "tam.misalignment_deg": 6,
    "tam.scale_e3": 3,
    "tam.bias_nT": 3,
    "field_error.bias_nT": 3,
    "dss.misalignment_deg": 3,
    "dss.mount_euler_deg": 3,
}


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _convert(value: Any, tp: Any, key: str, origin: str) -> Any:
    """Convert a YAML value to the annotated type ``tp`` (or raise ScenarioError)."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], key, origin)
    if _is_dataclass_type(tp):
        if not isinstance(value, dict):
            raise ScenarioError(
                f"scenario key '{key}' in {origin}: expected a mapping, got {value!r}"
            )
        return _from_dict(tp, value, key, origin)
    if typing.get_origin(tp) is list:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ScenarioError(f"scenario key '{key}' in {origin}: expected a list, got {value!r}")
        return [_convert(v, args[0], key, origin) for v in value]
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(
                f"scenario key '{key}' in {origin}: expected true/false, got {value!r}"
            )
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(
                f"scenario key '{key}' in {origin}: expected a number, got {value!r}"
            )
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            raise ScenarioError(
                f"scenario key '{key}' in {origin}: expected an integer, got {value!r}"
            )
        return int(value)
    if tp is str:
        if isinstance(value, _dt.datetime):  # YAML parses unquoted ISO timestamps
            if value.tzinfo is not None:
                value = value.astimezone(_dt.UTC).replace(tzinfo=None)
            return value.isoformat()
        if isinstance(value, _dt.date):
            return value.isoformat()
        if not isinstance(value, str):
            raise ScenarioError(
                f"scenario key '{key}' in {origin}: expected a string, got {value!r}"
            )
        return value
    raise TypeError(f"unsupported scenario field type {tp!r} for '{key}'")  # pragma: no cover


def _from_dict(cls: type, data: dict[str, Any], prefix: str, origin: str) -> Any:
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in names:
            raise ScenarioError(
                f"unknown scenario key '{key}' in {origin} (known keys here: {', '.join(names)})"
            )
        kwargs[k] = _convert(v, hints[k], key, origin)
    return cls(**kwargs)


def _check_key(dotted: str, origin: str) -> None:
    """Raise ScenarioError unless ``dotted`` names a field of the schema (or a field inside
    a section)."""
    cls: Any = Scenario
    parts = dotted.split(".")
    done: list[str] = []
    for p in parts:
        if not _is_dataclass_type(cls):
            raise ScenarioError(
                f"unknown scenario key '{dotted}' in {origin}: '{'.'.join(done)}' is not a section"
            )
        names = [f.name for f in dataclasses.fields(cls)]
        if p not in names:
            raise ScenarioError(
                f"unknown scenario key '{dotted}' in {origin} (known keys of "
                f"'{'.'.join(done) or 'scenario'}': {', '.join(names)})"
            )
        done.append(p)
        tp = _hints(cls)[p]
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            tp = [a for a in typing.get_args(tp) if a is not type(None)][0]
        cls = tp


def _validate(sc: Scenario) -> None:
    d = scenario_to_dict(sc)
    for key, n in _VEC_LEN.items():
        v: Any = d
        for p in key.split("."):
            v = v[p]
        if len(v) != n:
            raise ScenarioError(f"scenario key '{key}': expected {n} values, got {len(v)}")

    def bad(key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"scenario key '{key}' ({sc.source or 'scenario'}): {msg}")

    if sc.duration_s <= 0:
        raise bad("duration_s", "must be > 0")
    if sc.rates.gyro_hz <= 0 or sc.rates.position_hz <= 0:
        raise bad("rates", "rates must be > 0")
    if sc.rates.tam_hz is not None and sc.rates.tam_hz <= 0:
        raise bad("rates.tam_hz", "must be > 0")
    if sc.truth.substeps < 1:
        raise bad("truth.substeps", "must be >= 1")
    if sc.truth.field_interp_hz is not None and sc.truth.field_interp_hz <= 0:
        raise bad("truth.field_interp_hz", "must be > 0 (or null)")
    if not 0.0 < sc.launch.elevation_deg <= 90.0:
        raise bad("launch.elevation_deg", "must be in (0, 90]")
    if sc.launch.apogee_m <= sc.launch.alt_m:
        raise bad("launch.apogee_m", "must exceed the launch altitude")
    if sc.launch.clock_offset_s < 0:
        raise bad("launch.clock_offset_s", "must be >= 0")
    try:
        launch_ns(sc)
    except ValueError as e:
        raise bad("launch.utc", str(e)) from None
    m = sc.motion
    if m.type not in ("rich", "spin_coning"):
        raise bad("motion.type", f"must be 'rich' or 'spin_coning', got {m.type!r}")
    if not 0.0 <= m.ix_over_it < 1.0:
        raise bad("motion.ix_over_it", "must be in [0, 1)")
    for key, t, v in (
        ("motion.spin", m.spin.t_s, m.spin.rev_s),
        ("motion.coning", m.coning.t_s, m.coning.deg_s),
    ):
        if len(t) != len(v) or len(t) == 0:
            raise bad(key, "knot times and values must be non-empty lists of equal length")
        if np.any(np.diff(t) <= 0):
            raise bad(key + ".t_s", "knot times must increase")
    if m.coning.law not in ("constant", "linear", "exponential"):
        raise bad("motion.coning.law", f"must be constant/linear/exponential, got {m.coning.law!r}")
    if m.coning.law == "exponential" and min(m.coning.deg_s) <= 0:
        raise bad("motion.coning.deg_s", "exponential law needs positive amplitudes")
    if sc.gyro.noise_form not in ("sensor", "process"):
        raise bad("gyro.noise_form", f"must be 'sensor' or 'process', got {sc.gyro.noise_form!r}")
    if sc.gyro.sampling not in ("instantaneous", "mean"):
        raise bad("gyro.sampling", f"must be 'instantaneous' or 'mean', got {sc.gyro.sampling!r}")
    if sc.gyro.noise_form == "process" and sc.gyro.sampling != "instantaneous":
        raise bad("gyro.noise_form", "'process' needs gyro.sampling = 'instantaneous'")
    if sc.gyro.noise_form == "process" and sc.truth.substeps != 1:
        raise bad("gyro.noise_form", "'process' needs truth.substeps = 1 (noise per sample)")
    if any(x < 0 for x in sc.gyro.noise_deg_rt_s) or sc.tam.noise_nT < 0 or sc.dss.noise_px < 0:
        raise bad("noise", "noise levels must be >= 0")
    if sc.field_error.gm_tau_s <= 0 or sc.field_error.gm_std_nT < 0:
        raise bad("field_error", "gm_tau_s must be > 0 and gm_std_nT >= 0")


def scenario_from_dict(data: dict[str, Any], origin: str = "scenario dict") -> Scenario:
    """Build and validate a :class:`Scenario` from a (YAML) mapping.

    Args:
        data: nested mapping; missing keys take the defaults.
        origin: named in error messages (the file path).

    Raises:
        ScenarioError: unknown key, wrong type or invalid value.
    """
    if not isinstance(data, dict):
        raise ScenarioError(
            f"{origin}: a scenario must be a YAML mapping, got {type(data).__name__}"
        )
    sc = _from_dict(Scenario, data, "", origin)
    if not sc.source and origin != "scenario dict":
        sc.source = origin
    sc.validate()
    return typing.cast(Scenario, sc)


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """The scenario as a plain, JSON/YAML-serialisable nested dict (inverse of
    :func:`scenario_from_dict`)."""
    return dataclasses.asdict(sc)


def parse_overrides(pairs: list[str] | tuple[str, ...]) -> dict[str, object]:
    """Parse ``["key=value", ...]`` (``--set`` arguments) into an override dict.

    Raises:
        ScenarioError: an item without ``=``.
    """
    out: dict[str, object] = {}
    for p in pairs:
        if "=" not in p:
            raise ScenarioError(f"override {p!r} is not of the form key=value")
        k, v = p.split("=", 1)
        out[k.strip()] = v
    return out


def apply_overrides(
    data: dict[str, Any], overrides: dict[str, object] | None, origin: str = "override"
) -> dict[str, Any]:
    """Return a copy of ``data`` with dotted-key ``overrides`` applied (strings parsed as YAML).

    Raises:
        ScenarioError: an override key that is not in the schema.
    """
    import copy

    out = copy.deepcopy(data)
    for key, raw in (overrides or {}).items():
        _check_key(key, f"{origin} '{key}'")
        value = yaml.safe_load(raw) if isinstance(raw, str) else raw
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            nxt = node.get(p)
            if not isinstance(nxt, dict):
                nxt = {}
                node[p] = nxt
            node = nxt
        node[parts[-1]] = value
    return out


def _resolve(name_or_path: str | Path) -> Path:
    s = str(name_or_path)
    p = Path(s)
    if p.suffix in (".yaml", ".yml") or "/" in s or p.exists():
        if not p.exists():
            raise FileNotFoundError(f"scenario file not found: {p}")
        return p
    try:
        return config_path("scenarios", s + ".yaml")
    except FileNotFoundError:
        raise FileNotFoundError(
            f"unknown scenario {s!r}: no config/scenarios/{s}.yaml (give a name or a path)"
        ) from None


def load_scenario(name_or_path: str | Path, overrides: dict[str, object] | None = None) -> Scenario:
    """Load a scenario YAML file and apply dotted-key overrides.

    Args:
        name_or_path: ``"imef"`` (-> ``config/scenarios/imef.yaml``) or a file path.
        overrides: ``{"seed": 3, "gyro.noise_deg_rt_s": "[0.2,0.2,0.2]"}``; string values are
            parsed as YAML.

    Returns:
        The validated :class:`Scenario` (``source`` = the resolved file path).

    Raises:
        FileNotFoundError: no such scenario.
        ScenarioError: unknown key (in the file or an override), wrong type, bad value.
    """
    path = _resolve(name_or_path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario must be a YAML mapping")
    # Check the file alone first so an unknown key is reported against the file.
    _from_dict(Scenario, data, "", str(path))
    data = apply_overrides(data, overrides, origin=f"override of {path}")
    data["source"] = str(path)
    return scenario_from_dict(data, origin=str(path))


def _utc_ns(iso: str) -> int:
    s = iso.strip()
    if s.endswith("Z"):
        s = s[:-1] + "+00:00"
    t = _dt.datetime.fromisoformat(s)
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.UTC)
    epoch = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)
    d = t - epoch
    return (d.days * 86_400 + d.seconds) * 1_000_000_000 + d.microseconds * 1_000


def launch_ns(sc: Scenario) -> int:
    """Launch time, int64 ns UTC since the Unix epoch."""
    return _utc_ns(sc.launch.utc)


def first_sample_ns(sc: Scenario) -> int:
    """UTC stamp of the first sample: launch + ``launch.clock_offset_s`` [ns]."""
    return launch_ns(sc) + int(round(sc.launch.clock_offset_s * 1e9))
