"""Telemetry import: a CSV export -> a flight bag with the INTERFACES.md input topics.

``rocket-ads import TELEMETRY.csv --map MAP.yaml --out BAG [--storage mcap|sqlite3]``

The map (example: ``config/telemetry_map.yaml``) says which columns hold what, in which unit,
and how the time column is to be read::

    time:
      column: met_s            # the time column (any topic may override it: time_column)
      base: met                # utc | met (mission-elapsed time; needs launch_utc)
      unit: s                  # s | ms | us | ns  (ignored for ISO 8601 strings)
      launch_utc: "2005-07-10T12:00:00"
    topics:
      imu: {columns: [gx, gy, gz], unit: deg/s}      # deg/s | rad/s
      mag: {columns: [bx, by, bz], unit: gauss}      # nT | uT | gauss | T
      sun: {column: xc, unit: px}                    # px
      gps: {columns: [lat, lon, alt], units: [deg, deg, m]}   # lat/lon: deg | rad; alt: m | km

Each row may carry any subset of the topics: a topic takes the rows where all of its columns
are non-empty (the sun sensor, for instance, only has a value about once per spin).  Values are
converted to the estimator's units (rad/s, nT, px, geodetic deg / m) and written unchanged
otherwise: a ``nan`` in the file stays a NaN (the estimator rejects it and says so).  Time
values: UTC as seconds since the Unix epoch (decimal, parsed exactly to the nanosecond) or
ISO 8601 strings; MET as decimal seconds (or ``unit``) since ``launch_utc``.  Rows need not be
sorted.  The bag is written atomically (:class:`rocket_ads.bag_io.BagWriter`).

Errors (:class:`TelemetryError`, exit 1 from the command, no traceback): unreadable file, a
missing column (names it and lists those present), a missing or unknown unit (lists the
allowed ones), an unparsable value (names the file line and column), a missing required topic.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rocket_ads.flight import FlightData

__all__ = ["TelemetryError", "TelemetryMap", "import_telemetry", "read_telemetry",
           "run_import_command", "RATE_UNITS", "FIELD_UNITS"]  # fmt: skip

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: rate units -> factor to rad/s
RATE_UNITS: dict[str, float] = {"rad/s": 1.0, "deg/s": math.pi / 180.0}
#: magnetic field units -> factor to nT
FIELD_UNITS: dict[str, float] = {"nT": 1.0, "uT": 1e3, "gauss": 1e5, "G": 1e5, "T": 1e9}
#: sun centroid units -> factor to px
SUN_UNITS: dict[str, float] = {"px": 1.0}
#: angle units of latitude / longitude -> factor to deg
ANGLE_UNITS: dict[str, float] = {"deg": 1.0, "rad": 180.0 / math.pi}
#: altitude units -> factor to m
LENGTH_UNITS: dict[str, float] = {"m": 1.0, "km": 1e3}
#: time units of numeric time columns -> nanoseconds
TIME_UNITS: dict[str, int] = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
TOPIC_KEYS = ("imu", "mag", "sun", "gps")
_REQUIRED = ("imu", "mag", "sun", "gps")


class TelemetryError(RuntimeError):
    """The telemetry or its map cannot be imported; the message names file, column and row."""


@dataclass
class TopicMap:
    """Columns and units of one topic."""

    key: str
    columns: list[str]
    factors: list[float]
    time_column: str


@dataclass
class TelemetryMap:
    """A parsed map file (see the module docstring)."""

    time_column: str
    base: str
    time_unit: str
    launch_ns: int | None
    topics: dict[str, TopicMap]
    frames: dict[str, str]

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TelemetryMap:
        """Read and check a map YAML file.

        Raises:
            TelemetryError: unreadable file, missing keys, unknown units.
        """
        import yaml

        where = f"map {path}"
        try:
            data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as exc:
            raise TelemetryError(f"{where}: cannot read ({exc})") from exc
        if not isinstance(data, dict):
            raise TelemetryError(f"{where}: not a mapping")
        return cls.from_dict(data, where)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "map") -> TelemetryMap:
        """Build from the parsed YAML (see :meth:`load`)."""
        tm = data.get("time")
        if not isinstance(tm, dict) or "column" not in tm:
            raise TelemetryError(f"{where}: needs 'time: {{column: ..., base: utc|met}}'")
        base = str(tm.get("base", "utc"))
        if base not in ("utc", "met"):
            raise TelemetryError(f"{where}: time base {base!r} unknown (utc or met)")
        unit = str(tm.get("unit", "s"))
        if unit not in TIME_UNITS:
            raise TelemetryError(
                f"{where}: time unit {unit!r} unknown (one of {', '.join(TIME_UNITS)})"
            )
        launch_ns = None
        if base == "met":
            if "launch_utc" not in tm:
                raise TelemetryError(f"{where}: time base met needs time.launch_utc")
            launch_ns = _parse_iso(str(tm["launch_utc"]), f"{where}: time.launch_utc")
        tops = data.get("topics")
        if not isinstance(tops, dict):
            raise TelemetryError(f"{where}: needs a 'topics:' mapping ({', '.join(TOPIC_KEYS)})")
        unknown = sorted(set(tops) - set(TOPIC_KEYS))
        if unknown:
            raise TelemetryError(
                f"{where}: unknown topic key(s) {unknown} ({', '.join(TOPIC_KEYS)})"
            )
        topics = {}
        for key, spec in tops.items():
            topics[key] = _topic_map(key, spec, str(tm["column"]), f"{where}: topics.{key}")
        missing = [k for k in _REQUIRED if k not in topics]
        if missing:
            raise TelemetryError(f"{where}: required topic(s) {missing} not mapped")
        frames = {k: str(v) for k, v in (data.get("frames") or {}).items()}
        return cls(str(tm["column"]), base, unit, launch_ns, topics, frames)


def _topic_map(key: str, spec: Any, time_col: str, where: str) -> TopicMap:
    if not isinstance(spec, dict):
        raise TelemetryError(f"{where}: must be a mapping with columns and unit(s)")
    width = 1 if key == "sun" else 3
    cols = spec.get("columns", [spec["column"]] if "column" in spec else None)
    if not isinstance(cols, list) or len(cols) != width:
        raise TelemetryError(f"{where}: needs {width} column name(s) ('columns: [...]')")
    if key == "gps":
        units = spec.get("units")
        if not isinstance(units, list) or len(units) != 3:
            raise TelemetryError(
                f"{where}: needs 'units: [lat, lon, alt]' (deg|rad, deg|rad, m|km)"
            )
        tables = (ANGLE_UNITS, ANGLE_UNITS, LENGTH_UNITS)
        factors = [_unit(str(u), t, f"{where}.units[{i}]") for i, (u, t) in
                   enumerate(zip(units, tables))]  # fmt: skip
    else:
        if "unit" not in spec:
            table = {"imu": RATE_UNITS, "mag": FIELD_UNITS, "sun": SUN_UNITS}[key]
            raise TelemetryError(f"{where}: unit missing (one of {', '.join(table)})")
        table = {"imu": RATE_UNITS, "mag": FIELD_UNITS, "sun": SUN_UNITS}[key]
        factors = [_unit(str(spec["unit"]), table, f"{where}.unit")] * width
    return TopicMap(key, [str(c) for c in cols], factors, str(spec.get("time_column", time_col)))


def _unit(u: str, table: dict[str, float], where: str) -> float:
    if u not in table:
        raise TelemetryError(f"{where}: unit {u!r} unknown (one of {', '.join(table)})")
    return table[u]


def _parse_iso(text: str, where: str) -> int:
    s = text.strip().rstrip("Z")
    if s.endswith("+00:00"):
        s = s[:-6]
    try:
        return int(np.datetime64(s, "ns").astype(np.int64))
    except ValueError as exc:
        raise TelemetryError(f"{where}: {text!r} is not an ISO 8601 UTC time") from exc


def _parse_decimal_ns(text: str, scale: int, where: str) -> int:
    try:
        d = Decimal(text.strip())
    except InvalidOperation as exc:
        raise TelemetryError(f"{where}: {text!r} is not a number") from exc
    if not d.is_finite():
        raise TelemetryError(f"{where}: time {text!r} is not finite")
    return int((d * scale).to_integral_value())


def read_telemetry(csv_path: str | os.PathLike[str], tmap: TelemetryMap) -> FlightData:
    """Read a telemetry CSV with a map into a :class:`FlightData` (internal units).

    Raises:
        TelemetryError: see the module docstring.
    """
    out = _read_topics(csv_path, tmap, f"telemetry {csv_path}")
    g_t, g = out["imu"]
    m_t, m = out["mag"]
    s_t, s = out["sun"]
    p_t, p = out["gps"]
    return FlightData(
        gyro_t_ns=g_t, gyro=g, mag_t_ns=m_t, mag=m, sun_t_ns=s_t, sun=s[:, 0].copy(),
        pos_t_ns=p_t, lat_deg=p[:, 0].copy(), lon_deg=p[:, 1].copy(), alt_m=p[:, 2].copy(),
        meta={"source": "telemetry import", "telemetry": str(csv_path)},
    )  # fmt: skip


#: the columns of a trajectory file (:func:`read_trajectory`)
TRAJECTORY_COLUMNS = ("t", "lat_deg", "lon_deg", "alt_m")


def read_trajectory(path: str | os.PathLike[str]) -> tuple[I64, F64]:
    """A trajectory file: the alternative to ``gps/fix`` (INTERFACES.md, estimator parameter
    ``trajectory_file``).

    A CSV file with a header row naming at least the columns ``t`` (UTC: seconds since the
    Unix epoch, decimal, parsed exactly to the nanosecond, or ISO 8601), ``lat_deg``,
    ``lon_deg`` (WGS-84 geodetic, degrees) and ``alt_m`` (ellipsoidal altitude, metres), one
    row per position, any order (sorted here); ``#`` lines are comments.  Example::

        t,lat_deg,lon_deg,alt_m
        1120996800.0,69.2942,16.0205,20.0
        1120996800.1,69.2943,16.0206,85.4

    Returns:
        ``(t_ns, llh)``: stamps ``(L,)`` and ``[lat_deg, lon_deg, alt_m]`` rows ``(L, 3)``.

    Raises:
        TelemetryError: unreadable file, a missing column, an unparsable value (file line and
            column named), fewer than two rows, or a repeated stamp.
    """
    gps = TopicMap("gps", list(TRAJECTORY_COLUMNS[1:]), [1.0, 1.0, 1.0], "t")
    tmap = TelemetryMap("t", "utc", "s", None, {"gps": gps}, {})
    where = f"trajectory file {path}"
    t, v = _read_topics(path, tmap, where)["gps"]
    if t.size < 2:
        raise TelemetryError(f"{where}: {t.size} position row(s); at least two are needed")
    dup = np.flatnonzero(np.diff(t) == 0)
    if dup.size:
        raise TelemetryError(f"{where}: stamp {int(t[dup[0]])} ns appears more than once")
    return t, v


def _read_topics(
    csv_path: str | os.PathLike[str], tmap: TelemetryMap, where: str
) -> dict[str, tuple[I64, F64]]:
    """The mapped topics of a CSV file as ``{key: (t_ns sorted, values (n, columns))}``."""
    try:
        with open(csv_path, newline="", encoding="utf-8") as fh:
            # (file line number, text) of the lines that are not comments: messages name the
            # line of the file, which an editor shows, not the count of data rows
            lines = [(n, s) for n, s in enumerate(fh, start=1) if not s.lstrip().startswith("#")]
            reader = csv.reader(s for _, s in lines)
            rows: list[list[str]] = []
            line_of: list[int] = []
            used = 0  # lines the reader has taken (a quoted cell may span lines)
            for row in reader:
                line_of.append(lines[used][0])
                rows.append(row)
                used = reader.line_num
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TelemetryError(f"{where}: cannot read ({exc})") from exc
    if not rows:
        raise TelemetryError(f"{where}: empty file")
    header = [h.strip() for h in rows[0]]
    col = {h: i for i, h in enumerate(header)}
    body = list(zip(line_of[1:], rows[1:]))
    for tp in tmap.topics.values():
        for c in [tp.time_column, *tp.columns]:
            if c not in col:
                raise TelemetryError(
                    f"{where}: column {c!r} (topic {tp.key}) missing; the file has "
                    f"{', '.join(header)}"
                )
    scale = TIME_UNITS[tmap.time_unit]
    out: dict[str, tuple[I64, F64]] = {}
    for key, tp in tmap.topics.items():
        ci = [col[c] for c in tp.columns]
        ti = col[tp.time_column]
        ts: list[int] = []
        vals: list[list[float]] = []
        for r, row in body:
            cells = [row[i].strip() if i < len(row) else "" for i in ci]
            if any(c == "" for c in cells):
                continue
            tcell = row[ti].strip() if ti < len(row) else ""
            if tcell == "":
                raise TelemetryError(f"{where}: line {r}: time column {tp.time_column!r} empty")
            wt = f"{where}: line {r}, column {tp.time_column!r}"
            if tmap.base == "utc":
                if any(ch in tcell for ch in "T:") or tcell.count("-") >= 2:
                    t = _parse_iso(tcell, wt)
                else:
                    t = _parse_decimal_ns(tcell, scale, wt)
            else:
                assert tmap.launch_ns is not None
                t = tmap.launch_ns + _parse_decimal_ns(tcell, scale, wt)
            try:
                v = [float(c) * f for c, f in zip(cells, tp.factors)]
            except ValueError as exc:
                raise TelemetryError(f"{where}: line {r}: {exc} (topic {key})") from exc
            ts.append(t)
            vals.append(v)
        t_arr = np.asarray(ts, dtype=np.int64)
        v_arr = np.asarray(vals, dtype=np.float64).reshape(-1, len(ci))
        order = np.argsort(t_arr, kind="stable")
        out[key] = (t_arr[order], v_arr[order])
        if t_arr.size == 0:
            raise TelemetryError(f"{where}: no rows with values for topic {key} ({tp.columns})")
    return out


def import_telemetry(
    csv_path: str | os.PathLike[str],
    map_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    storage: str = "mcap",
) -> FlightData:
    """CSV + map -> bag at ``out`` (atomic); returns the flight written."""
    from rocket_ads import bag_io

    tmap = TelemetryMap.load(map_path)
    flight = read_telemetry(csv_path, tmap)
    flight.meta["map"] = str(map_path)
    fr = tmap.frames
    bag_io.write_flight(
        flight,
        Path(out),
        storage=storage,
        imu_frame=fr.get("imu", "imu"),
        mag_frame=fr.get("mag", "tam"),
        sun_frame=fr.get("sun", "sun_sensor"),
        gps_frame=fr.get("gps", "gps"),
    )
    return flight


def run_import_command(args: Any) -> int:
    """``rocket-ads import``: ``args.telemetry, args.map, args.out, args.storage``."""
    flight = import_telemetry(args.telemetry, args.map, args.out, storage=args.storage)
    print(
        f"imported {args.telemetry}: {flight.gyro_t_ns.size} gyro, {flight.mag_t_ns.size} TAM, "
        f"{flight.sun_t_ns.size} sun, {flight.pos_t_ns.size} position samples -> {args.out}"
    )
    return 0
