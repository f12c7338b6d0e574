"""Times, positions and distance travelled: CSV tables of timestamps, odometry and GPS, in numpy.

Every table has a key column, either a frame index (tied to that frame's time) or a time (interpolated
to the frame times), and value columns. Times are seconds (float) unless the column name ends in `_ns`
(integer nanoseconds); ISO 8601 strings are accepted too. Names are matched case-insensitively.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcaplace.errors import McaplaceError

FRAME_KEYS = ("frame_index", "frame", "index", "idx")
FILE_KEYS = ("file", "filename", "name", "path")
TIME_KEYS = ("time_ns", "timestamp_ns", "stamp_ns", "time", "timestamp", "stamp", "t", "time_s", "elapsed_s")
EARTH_RADIUS_M = 6_371_008.8


def parse_time_ns(text: str, ns: bool = False) -> int:
    """A time as nanoseconds since the UNIX epoch: integer ns, float seconds, or ISO 8601."""
    text = text.strip()
    if ns:
        return _in_time_range(int(text))
    try:
        seconds = float(text)
    except ValueError:
        seconds = None
    if seconds is not None:
        if not math.isfinite(seconds):
            raise ValueError(f"time {text!r} is not a finite number")
        if not 0 <= seconds <= MAX_TIME_NS / 1e9:  # said before the float is made an integer
            raise ValueError(f"time {text!r} s is outside 1970 to 2262")
        return _in_time_range(int(round(seconds * 1e9)))
    stamp = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=dt.timezone.utc)
    return _in_time_range(datetime_ns(stamp))


def datetime_ns(stamp: dt.datetime) -> int:
    """Nanoseconds since the UNIX epoch of an aware datetime, exactly (no float on the way)."""
    delta = stamp - dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


MAX_TIME_NS = 2**63 - 1  # MCAP times are unsigned 64-bit; mcaplace's arrays are signed
MAX_FRAME_INDEX = 2**62  # more frames than any recording has (and int64 arithmetic stays exact)


def _in_time_range(ns: int) -> int:
    if not 0 <= ns <= MAX_TIME_NS:
        raise ValueError(f"time {ns} ns is outside 1970 to 2262 (0 to 2^63 - 1 ns)")
    return ns


def parse_start_time(text: str) -> int:
    """`--start-time`: integer nanoseconds or ISO 8601."""
    text = text.strip()
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return parse_time_ns(text)
    except ValueError:
        raise McaplaceError(None, f"--start-time {text!r} is neither nanoseconds nor an ISO 8601 time") from None


@dataclass
class Table:
    """A parsed CSV: `key_kind` is 'frame', 'file' or 'time'; `keys` holds ints (frame, time ns) or names."""

    path: Path
    key_kind: str
    keys: list
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    lines: list[int] = field(default_factory=list)  # file line of each row, for messages


def _find(header: list[str], names: tuple[str, ...]) -> int | None:
    lowered = [h.strip().lower() for h in header]
    for name in names:
        if name in lowered:
            return lowered.index(name)
    return None


def csv_rows(path: Path, empty: str) -> list[tuple[int, list[str]]]:
    """(line number, cells) of every non-blank row of a CSV (a BOM allowed); the first is the header.
    A file that cannot be read, or has no rows, is an error naming it (`empty` says what is required)."""
    if not path.is_file():
        raise McaplaceError(path, "is a folder, not a CSV file" if path.is_dir() else "no such file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [(n, r) for n, r in enumerate(csv.reader(f), start=1) if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise McaplaceError(path, f"cannot read CSV: {exc}") from None
    if not rows:
        raise McaplaceError(path, f"empty CSV ({empty})")
    return rows


def read_table(path: str | Path, value_columns: dict[str, tuple[str, ...]], required: tuple[str, ...],
               key_kinds: tuple[str, ...] = ("frame", "time"), skip_empty: tuple[str, ...] = (),
               time_values: tuple[str, ...] = (), ranges: dict[str, tuple[float, float]] | None = None) -> Table:
    """Read a CSV with a header into a Table.

    `value_columns` maps our name to accepted header names; `required` lists the names that must be there.
    Rows where any of `skip_empty` is blank are dropped (e.g. GPS rows without a fix). Columns named in
    `time_values` hold times, parsed to integer ns; other values must be finite and within `ranges`.
    """
    path = Path(path)
    ranges = ranges or {}
    (_, header), body = (rows := csv_rows(path, "a header row is required"))[0], rows[1:]
    key_col: int | None = None
    kind = ""
    for candidate, names in (("frame", FRAME_KEYS), ("file", FILE_KEYS), ("time", TIME_KEYS)):
        if candidate in key_kinds and (col := _find(header, names)) is not None:
            key_col, kind = col, candidate
            break
    if key_col is None or not kind:
        wanted = " or ".join({"frame": "frame_index", "file": "file", "time": "time/time_ns"}[k] for k in key_kinds)
        raise McaplaceError(path, f"missing key column ({wanted}); header is {','.join(header)}")
    cols = {}
    for name, aliases in value_columns.items():
        col = _find(header, aliases)
        if col is None and name in required:
            raise McaplaceError(path, f"missing column {aliases[0]!r}; header is {','.join(header)}")
        if col is not None:
            cols[name] = col
    time_in_ns = header[key_col].strip().lower().endswith("_ns")
    keys: list[int | str] = []
    lines: list[int] = []
    values: dict[str, list] = {name: [] for name in cols}
    for line, row in body:
        if any(cols[name] >= len(row) or not row[cols[name]].strip() for name in skip_empty if name in cols):
            continue
        try:
            raw_key = row[key_col].strip()
            key: int | str
            if kind == "frame":
                key = int(raw_key)
                if not 0 <= key < MAX_FRAME_INDEX:
                    raise ValueError("negative frame index" if key < 0 else "frame index beyond 2^62")
            elif kind == "time":
                key = parse_time_ns(raw_key, ns=time_in_ns)
            else:
                key = raw_key
            for name, col in cols.items():
                cell = row[col].strip() if col < len(row) else ""
                if name in time_values:
                    if not cell:
                        raise ValueError("empty time")
                    values[name].append(parse_time_ns(cell, ns=header[col].strip().lower().endswith("_ns")))
                else:
                    value = float(cell) if cell else math.nan
                    low, high = ranges.get(name, (-math.inf, math.inf))
                    if cell and not (math.isfinite(value) and low <= value <= high):
                        where = header[col].strip()
                        raise ValueError(f"{where} {cell} is not a finite number"
                                         + (f" within {low:g} to {high:g}" if math.isfinite(low) else ""))
                    values[name].append(value)
        except (ValueError, IndexError) as exc:
            raise McaplaceError(path, f"line {line}: cannot parse {row!r}: {exc}") from None
        for name in cols:
            if name in required and name not in time_values and math.isnan(values[name][-1]):
                raise McaplaceError(path, f"line {line}: empty value in column {header[cols[name]].strip()!r}")
        keys.append(key)
        lines.append(line)
    if not keys:
        raise McaplaceError(path, "no data rows")
    if kind in ("frame", "time"):
        k = np.asarray(keys, dtype=np.int64)
        bad = np.nonzero(np.diff(k) <= 0)[0]
        if bad.size:
            what = "frame indices" if kind == "frame" else "times"
            raise McaplaceError(path, f"line {lines[bad[0] + 1]}: {what} go backwards or repeat")
    arrays = {n: np.asarray(v, dtype=np.int64 if n in time_values else np.float64) for n, v in values.items()}
    return Table(path, kind, keys, arrays, lines)


def table_interpolator(table: Table, values: np.ndarray):
    """f(source_index, time_ns) -> value: by frame index, or by time; interpolated between rows and held
    at the ends, so that frames without a row (e.g. GPS outside coverage) still get a value."""
    keys = np.asarray(table.keys, dtype=np.int64)
    origin = keys[0]
    x = (keys - origin).astype(np.float64)
    if table.key_kind == "frame":
        return lambda index, t: float(np.interp(index - origin, x, values))
    return lambda index, t: float(np.interp(t - origin, x, values))


def haversine(lat1, lon1, lat2, lon2) -> np.ndarray:
    """Great-circle distance in metres between points given in degrees (arrays broadcast)."""
    lat1, lon1, lat2, lon2 = (np.radians(v) for v in (lat1, lon1, lat2, lon2))
    h = np.sin((lat2 - lat1) / 2) ** 2 + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def haversine_path(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """Cumulative great-circle distance (metres) along a sequence of positions, starting at 0."""
    step = haversine(lat_deg[:-1], lon_deg[:-1], lat_deg[1:], lon_deg[1:])
    return np.concatenate([[0.0], np.cumsum(step)])


def path_length(xyz: np.ndarray) -> np.ndarray:
    """Cumulative Euclidean path length of (N, 2 or 3) positions, starting at 0."""
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)])


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """(N,) yaw in radians -> (N, 4) quaternions x, y, z, w about +z."""
    half = yaw / 2
    zeros = np.zeros_like(yaw)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1)


def interpolate_distance(sample_times: np.ndarray, sample_distance: np.ndarray, frame_times: np.ndarray) -> np.ndarray:
    """Distance travelled at each frame time from (time, cumulative distance) samples, held at the ends."""
    if len(sample_times) == 0:
        return np.zeros(len(frame_times))
    t0 = sample_times[0]
    return np.interp((frame_times - t0).astype(np.float64), (sample_times - t0).astype(np.float64), sample_distance)


GPS_COLUMNS = {"latitude": ("latitude", "lat"), "longitude": ("longitude", "lon", "lng", "long"),
               "altitude": ("altitude", "alt", "height")}
ODOM_COLUMNS = {"x": ("x", "pos_x", "position_x"), "y": ("y", "pos_y", "position_y"), "z": ("z", "pos_z", "position_z"),
                "yaw": ("yaw", "theta", "heading"), "qx": ("qx",), "qy": ("qy",), "qz": ("qz",), "qw": ("qw",)}


GPS_RANGES = {"latitude": (-90.0, 90.0), "longitude": (-180.0, 180.0), "altitude": (-1e5, 1e6)}
# Positions within a million kilometres: beyond, sums of steps overflow long before a route ends.
ODOM_RANGES = {k: (-1e9, 1e9) for k in ("x", "y", "z")} | {k: (-1e3, 1e3) for k in ("yaw", "qx", "qy", "qz", "qw")}


def read_gps(path) -> Table:
    # Rows without a fix (blank latitude or longitude) are skipped: Nordland's route file has them.
    return read_table(path, GPS_COLUMNS, ("latitude", "longitude"), skip_empty=("latitude", "longitude"),
                      ranges=GPS_RANGES)


def read_odometry(path) -> Table:
    table = read_table(path, ODOM_COLUMNS, ("x", "y"), ranges=ODOM_RANGES)
    quat = [c for c in ("qx", "qy", "qz", "qw") if c in table.columns]
    if quat and len(quat) != 4:
        raise McaplaceError(path, "a quaternion needs all of qx, qy, qz, qw")
    return table
