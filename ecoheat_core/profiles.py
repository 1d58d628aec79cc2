"""Target speed profiles: the ``t_s,v_mps`` CSV format, its strict reader, and built-in trips.

Limits (a profile is untrusted input; beyond them it is refused at once with a clear error,
before anything runs): at most ``MAX_PROFILE_ROWS`` = 864,000 samples (24 h at 10 Hz, the loop's
rate), at most ``MAX_PROFILE_DURATION_S`` = 24 h, and a file of at most ``MAX_PROFILE_BYTES`` =
32 MiB (the rows, at up to ~38 characters each), of lines of at most ``MAX_PROFILE_LINE_BYTES``
= 1 KiB. Times are >= 0 and increase. The file is read streaming: a file whose size
is over the byte limit is refused without being read, one of too many lines after a count of its
line ends (1 MiB at a time: a 10^6-row file is refused in milliseconds); then the lines are
parsed as they are read, and the reading stops at the first line past the row limit or the first
byte past the byte limit (so a pipe, or a file growing meanwhile, is bounded too). What is held
is 16 bytes a sample read (at most ~14 MB), never the file.
"""

from __future__ import annotations

import csv
import math
import os
from array import array
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecoheat_core.lookup import interp_held, interp_held_run
from ecoheat_core.types import SpeedPreview

HEADER = ("t_s", "v_mps")
MAX_ACCEL_MPS2 = 4.0  # beyond a Prius's traction / a sane advisory
MAX_DECEL_MPS2 = 9.0
MAX_SPEED_MPS = 60.0
MAX_PROFILE_DURATION_S = 24 * 3600.0  # a day's driving; a longer "trip" is a mistake or abuse
MAX_PROFILE_ROWS = 864_000  # 24 h at 10 Hz (the tick rate): finer samples add nothing
MAX_PROFILE_BYTES = 32 * 1024 * 1024
MAX_PROFILE_LINE_BYTES = 1024  # a row is two numbers: ~38 characters at most
_LIMITS = "24 h at 10 Hz"


class ProfileError(ValueError):
    """A malformed profile: the message names the file and line."""


@dataclass(frozen=True)
class Profile:
    t_s: np.ndarray
    v_mps: np.ndarray
    name: str = ""

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def distance_m(self) -> float:
        return float(np.trapezoid(self.v_mps, self.t_s))


def _check_line(t, v, i: int, source: str, first_line: int) -> None:
    """The per-sample rules, for sample ``i`` (raises on the first that fails)."""
    line = first_line + i
    if not (math.isfinite(t[i]) and math.isfinite(v[i])):
        raise ProfileError(f"{source}:{line}: value is not a finite number")
    if t[i] < 0:
        raise ProfileError(f"{source}:{line}: negative time {t[i]}")
    if v[i] < 0:
        raise ProfileError(f"{source}:{line}: negative speed {v[i]}")
    if v[i] > MAX_SPEED_MPS:
        raise ProfileError(f"{source}:{line}: speed {v[i]} m/s above {MAX_SPEED_MPS}")
    if i and t[i] <= t[i - 1]:
        raise ProfileError(f"{source}:{line}: time {t[i]} does not increase")
    if i:
        a = (v[i] - v[i - 1]) / (t[i] - t[i - 1])
        if a > MAX_ACCEL_MPS2 or a < -MAX_DECEL_MPS2:
            raise ProfileError(f"{source}:{line}: impossible acceleration {a:.2f} m/s^2")


def validate(t_s, v_mps, *, source: str = "profile", first_line: int = 2) -> Profile:
    t = np.asarray(t_s, float)
    v = np.asarray(v_mps, float)
    if t.ndim != 1 or t.shape != v.shape or t.size < 2:
        raise ProfileError(f"{source}: need at least two samples of t_s and v_mps")
    if t.size > MAX_PROFILE_ROWS:
        raise ProfileError(f"{source}: {t.size} samples, more than the {MAX_PROFILE_ROWS} "
                           f"allowed ({_LIMITS})")
    # the rules at once over the arrays; the first failing sample is then named by the scalar
    # checks (the same message as a sample-by-sample walk)
    with np.errstate(all="ignore"):
        bad = ~(np.isfinite(t) & np.isfinite(v)) | (t < 0) | (v < 0) | (v > MAX_SPEED_MPS)
        dt, dv = np.diff(t), np.diff(v)
        a = dv / dt
        bad[1:] |= ~(dt > 0) | (a > MAX_ACCEL_MPS2) | (a < -MAX_DECEL_MPS2)
    if bad.any():
        _check_line(t, v, int(np.argmax(bad)), source, first_line)
    if t[-1] - t[0] > MAX_PROFILE_DURATION_S:
        raise ProfileError(f"{source}: lasts {t[-1] - t[0]:.0f} s, more than the "
                           f"{MAX_PROFILE_DURATION_S:.0f} s (24 h) allowed")
    return Profile(t_s=t - t[0], v_mps=v, name=source)


def _too_many_lines(path: Path, lines: int) -> ProfileError:
    return ProfileError(f"{path}: {lines} lines or more, more than the header and the "
                        f"{MAX_PROFILE_ROWS} samples allowed ({_LIMITS})")


def _too_many_bytes(path: Path) -> ProfileError:
    return ProfileError(f"{path}: more than the {MAX_PROFILE_BYTES} bytes allowed")


def _count_lines(fh, path: Path) -> None:
    """A file's lines counted a chunk at a time (no line parsed, 1 MiB held), stopping at the
    first chunk past the row or the byte limit; then back to the start. So a file of too many
    rows is refused in milliseconds, without its lines parsed first."""
    lines, left = 0, MAX_PROFILE_BYTES + 1
    while chunk := fh.read(min(1 << 20, left)):
        left -= len(chunk)
        if not left:
            raise _too_many_bytes(path)
        lines += chunk.count(b"\n")
        if lines > MAX_PROFILE_ROWS + 1:
            raise _too_many_lines(path, lines)
    fh.seek(0)


def _lines(fh, path: Path) -> Iterator[str]:
    """The file's lines, decoded, read one at a time; refused as soon as more than
    ``MAX_PROFILE_BYTES`` have been read (a file growing meanwhile, or a pipe, stays bounded:
    at most the limit plus one byte is ever asked for, a line without end included)."""
    left, n = MAX_PROFILE_BYTES + 1, 0
    while line := fh.readline(min(left, MAX_PROFILE_LINE_BYTES + 1)):
        left -= len(line)
        n += 1
        if not left:
            raise _too_many_bytes(path)
        if len(line) > MAX_PROFILE_LINE_BYTES:
            raise ProfileError(f"{path}:{n}: line longer than {MAX_PROFILE_LINE_BYTES} bytes: "
                               "not a t_s,v_mps row")
        try:
            yield line.decode("utf-8")  # a "\n" never falls inside a UTF-8 character
        except UnicodeDecodeError as exc:
            raise ProfileError(f"{path}: cannot read ({exc})") from None


def _parse(lines: Iterator[str], path: Path) -> tuple[array, array]:
    """``(t_s, v_mps)`` from a ``t_s,v_mps`` CSV's lines, parsed as they come: the header, two
    numbers a row, and at most ``MAX_PROFILE_ROWS`` samples (refused at the first line
    beyond, so a huge file is never held: 16 bytes a sample)."""
    rows = csv.reader(lines)
    first = next(rows, None)
    if first is None or tuple(c.strip() for c in first) != HEADER:
        got = ",".join(first) if first else "(empty file)"
        raise ProfileError(f"{path}:1: header must be 't_s,v_mps', got {got!r}")
    t, v = array("d"), array("d")
    limit = MAX_PROFILE_ROWS + 1
    for row in rows:
        if rows.line_num > limit:  # physical lines so far, the header and blank lines included
            raise _too_many_lines(path, rows.line_num)
        if len(row) == 2:
            try:
                ti, vi = float(row[0]), float(row[1])
            except ValueError:
                if row[0].strip() or row[1].strip():
                    raise ProfileError(f"{path}:{rows.line_num}: not a number: "
                                       f"{','.join(row)!r}") from None
                continue  # a blank row
            t.append(ti)
            v.append(vi)
        elif row and any(c.strip() for c in row):
            raise ProfileError(f"{path}:{rows.line_num}: expected 2 columns, got {len(row)}")
    return t, v


def read_profile(path: str | Path) -> Profile:
    """Read a ``t_s,v_mps`` CSV strictly and streaming, within the limits (module doc): a file
    whose size is over the byte limit is refused before any of it is read, one of too many lines
    before any line is parsed (``_count_lines``); then the lines are parsed as they are read,
    and the reading stops at the first line past the row or the byte limit (a pipe, or a file
    that grew meanwhile)."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > MAX_PROFILE_BYTES:
                raise ProfileError(f"{path}: {size} bytes, more than the {MAX_PROFILE_BYTES} "
                                   f"allowed for a profile ({_LIMITS})")
            if fh.seekable():  # a file (not a pipe): refused by its line count before parsing
                _count_lines(fh, path)
            t, v = _parse(_lines(fh, path), path)
    except FileNotFoundError:
        raise ProfileError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ProfileError(f"{path}: is a directory, not a profile") from None
    except csv.Error as exc:  # e.g. a field beyond csv's size limit
        raise ProfileError(f"{path}: not a t_s,v_mps CSV ({exc})") from None
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read ({exc})") from None
    return validate(np.array(t, float), np.array(v, float), source=str(path))


def write_profile(path: str | Path, t_s, v_mps) -> None:
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        for t, v in zip(t_s, v_mps):
            w.writerow((f"{t:.3f}", f"{v:.4f}"))


def _ramp(v_from: float, v_to: float, rate_mps2: float, dt_s: float) -> list[float]:
    """A jerk-limited (cosine-shaped) speed change at an average rate."""
    dur = abs(v_to - v_from) / rate_mps2
    n = max(int(round(dur / dt_s)), 1)
    return [v_from + (v_to - v_from) * 0.5 * (1 - math.cos(math.pi * k / n)) for k in range(1, n + 1)]


def city_profile(legs: list[tuple[float, float, float]], *, accel_mps2: float = 1.0,
                 decel_mps2: float = 1.1, dt_s: float = 1.0, start_stop_s: float = 3.0,
                 name: str = "city") -> Profile:
    """Legs of (cruise speed m/s, cruise time s, stop time s): start, cruise, brake, wait."""
    v = [0.0] * int(start_stop_s / dt_s)
    for v_cruise, cruise_s, stop_s in legs:
        v += _ramp(v[-1] if v else 0.0, v_cruise, accel_mps2, dt_s)
        v += [v_cruise] * int(cruise_s / dt_s)
        v += _ramp(v_cruise, 0.0, decel_mps2, dt_s)
        v += [0.0] * int(stop_s / dt_s)
    t = np.arange(len(v)) * dt_s
    return validate(t, v, source=name)


def default_profile() -> Profile:
    """The built-in ~550 s, 3.5 km city trip with a ~100 s stop (its third) starting near t = 300 s:
    the paper's calibration drive for the cold-weather coolant behaviour."""
    legs = [(15.5, 36.0, 45.0), (17.5, 34.0, 55.0), (16.5, 30.0, 100.0), (17.5, 34.0, 35.0), (15.5, 30.0, 5.0)]
    return city_profile(legs, accel_mps2=1.3, decel_mps2=1.5, name="default-city")


class ProfileTarget:
    """Fast scalar interpolation of a target profile (held at its ends)."""

    def __init__(self, t_s, v_mps) -> None:
        self.t = [float(x) for x in t_s]
        self.v = [float(x) for x in v_mps]
        self._ta, self._va = np.asarray(self.t), np.asarray(self.v)  # for sample()

    def __call__(self, t_s: float) -> float:
        return interp_held(t_s, self.t, self.v)

    def sample(self, t0_s: float, dt_s: float, n: int) -> tuple[float, ...]:
        """``self(t0_s + k dt_s)`` for k = 0 .. n-1, in one pass (``lookup.interp_held_run``)."""
        return interp_held_run(t0_s, dt_s, n, self._ta, self._va)


def preview_from_profile(t_s, v_mps, t_now_s: float, horizon_s: float, dt_s: float = 1.0,
                         target: ProfileTarget | None = None) -> SpeedPreview:
    """The planned speed from ``t_now_s`` on, as a known-a-priori profile gives it (the paper's
    eco-heating experiments)."""
    f = target or ProfileTarget(t_s, v_mps)
    n = int(round(horizon_s / dt_s)) + 1
    return SpeedPreview(t0_s=t_now_s, dt_s=dt_s, v_mps=f.sample(t_now_s, dt_s, n))


# ---------------------------------------------------------------- the registry of built-in trips
CYCLES_DIR = Path(__file__).resolve().parent / "params" / "cycles"  # scripts/make_cycles.py
FTP_SOAK_S = 600.0  # FTP-75: 10 min soak between bag 2 and bag 3
FTP_BAG1_END_S = 505.0  # UDDS: bags 1 and 3 are its first 505 s, bag 2 the rest (40 CFR 86.115)
CITY_FAMILY_SIZE = 20


def _cycle(name: str) -> Profile:
    p = read_profile(CYCLES_DIR / f"{name}.csv")
    return Profile(t_s=p.t_s, v_mps=p.v_mps, name=name)


def ftp_schedule() -> Profile:
    """The FTP-75 schedule as one trace: UDDS (bags 1-2), the 10 min soak at standstill, bag 3
    (the UDDS's first 505 s). ``ecoheat validate`` runs the procedure itself (the car parked
    during the soak); driven as one profile, the car stands with its engine logic running."""
    u = _cycle("udds")
    dt = float(u.t_s[1] - u.t_s[0])
    bag3 = u.v_mps[u.t_s <= FTP_BAG1_END_S]
    v = np.r_[u.v_mps, np.zeros(int(FTP_SOAK_S / dt)), bag3]
    return validate(np.arange(v.size) * dt, v, source="ftp")


def city_family(index: int, *, seed: int = 0) -> Profile:
    """Trip ``index`` of a seeded family of city trips like the paper's calibration drive:
    500-600 s, 3.3-4 km, 4-7 stops, one of them 80-120 s long starting between t = 250 and
    350 s (rejection sampling of leg speeds, cruise and stop times)."""
    if not 0 <= index < 10_000:
        raise ProfileError(f"city-family: trip index {index} outside 0..9999")
    rng = np.random.default_rng([seed, index, 7730])
    for _ in range(10_000):
        n = int(rng.integers(4, 8))
        long_k = int(rng.integers(1, n - 1))
        legs = [(float(rng.uniform(12.0, 17.5)), float(rng.uniform(15.0, 45.0)),
                 float(rng.uniform(5.0, 45.0))) for _ in range(n)]
        legs[long_k] = (legs[long_k][0], legs[long_k][1], float(rng.uniform(80.0, 120.0)))
        legs[-1] = (legs[-1][0], legs[-1][1], 5.0)  # the trip ends at its last stop
        p = city_profile(legs, accel_mps2=1.3, decel_mps2=1.5, name=f"city-family-{index}")
        stops = _stops(p)
        long_stops = [(a, b) for a, b in stops if b - a >= 80.0]
        if not (500.0 <= p.duration_s <= 600.0 and 3300.0 <= p.distance_m() <= 4000.0
                and 4 <= len(stops) <= 7 and len(long_stops) == 1
                and 250.0 <= long_stops[0][0] <= 350.0):
            continue
        return p
    raise ProfileError(f"city-family-{index}: no trip met the family's limits")


def standstills(t_s, v_mps, stop_mps: float = 0.1) -> list[tuple[float, float]]:
    """(start, end) time of each standstill of a profile after it first moved, the final one
    included."""
    out, start, moved = [], None, False
    for t, v in zip(t_s, v_mps):
        if v > stop_mps:
            moved = True
            if start is not None:
                out.append((start, float(t)))
                start = None
        elif moved and start is None:
            start = float(t)
    if start is not None:
        out.append((start, float(t_s[-1])))
    return out


def _stops(p: Profile) -> list[tuple[float, float]]:
    return standstills(p.t_s, p.v_mps)


# name -> (builder, description). CLI choices (``--profile NAME``) and docs derive from it; a
# family trip is named ``city-family-N`` (N = 0..19 in the experiments; any N builds).
BUILTIN_PROFILES = {
    "city": (default_profile, "the built-in ~525 s, 3.7 km city trip with a ~100 s third stop"),
    "udds": (lambda: _cycle("udds"), "EPA UDDS (FTP bags 1-2), 1369 s, 12.0 km"),
    "hwfet": (lambda: _cycle("hwfet"), "EPA highway fuel economy test, 765 s, 16.5 km"),
    "ftp": (ftp_schedule, "EPA FTP-75 schedule: UDDS, 10 min soak, bag 3"),
    "city-family-0": (lambda: city_family(0), f"trip 0 of the seeded city family "
                                              f"(city-family-0..{CITY_FAMILY_SIZE - 1})"),
}


def _family_index(spec) -> int | None:
    """N of a ``city-family-N`` name, else ``None``."""
    if isinstance(spec, str) and spec.startswith("city-family-") and spec[12:].isdigit():
        return int(spec[12:])
    return None


def is_profile_name(spec) -> bool:
    """``spec`` names a built-in profile (``BUILTIN_PROFILES`` or ``city-family-N``)."""
    return (isinstance(spec, str) and spec in BUILTIN_PROFILES) or _family_index(spec) is not None


def profile_by_name_or_path(spec: str | Path) -> Profile:
    """A built-in profile by name (``BUILTIN_PROFILES``) or a ``t_s,v_mps`` CSV file."""
    if isinstance(spec, str) and spec in BUILTIN_PROFILES:
        return BUILTIN_PROFILES[spec][0]()
    if _family_index(spec) is not None:
        return city_family(_family_index(spec))
    if isinstance(spec, str) and not Path(spec).suffix and not Path(spec).exists():
        raise ProfileError(f"unknown profile {spec!r}: not a file, and not a built-in "
                           f"({', '.join(BUILTIN_PROFILES)}, city-family-N)")
    return read_profile(spec)


def default_profile_arrays() -> tuple[np.ndarray, np.ndarray]:
    """The built-in city trip as ``(t_s, v_mps)`` arrays."""
    p = default_profile()
    return p.t_s, p.v_mps


# ------------------------------------------------- the eco-heating profile: a stop extended
THIRD_STOP_EXTRA_S = 60.0  # how much longer the third stop is made (paper: "extended")
STOP_SPEED_MPS = 0.1


def find_stops(t_s, v_mps, stop_mps: float = STOP_SPEED_MPS) -> list[tuple[int, int]]:
    """(first, last) sample index of each standstill after the car first moved."""
    v = np.asarray(v_mps, dtype=float)
    moving = np.nonzero(v > stop_mps)[0]
    if len(moving) == 0:
        return []
    stops, i, n = [], int(moving[0]), len(v)
    while i < n:
        if v[i] <= stop_mps:
            j = i
            while j + 1 < n and v[j + 1] <= stop_mps:
                j += 1
            stops.append((i, j))
            i = j + 1
        else:
            i += 1
    return stops


def extend_stop(t_s, v_mps, index: int, extra_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The profile with ``extra_s`` of standstill inserted in the middle of stop ``index``
    (0-based, see ``find_stops``); uniform sampling kept. Raises ValueError if there is no such
    stop."""
    t, v = np.asarray(t_s, dtype=float), np.asarray(v_mps, dtype=float)
    stops = find_stops(t, v)
    if not 0 <= index < len(stops):
        raise ValueError(f"profile has {len(stops)} stops; stop {index + 1} cannot be extended")
    dt = float(np.median(np.diff(t)))
    i0, i1 = stops[index]
    mid = (i0 + i1) // 2
    k = int(round(extra_s / dt))
    v2 = np.r_[v[:mid + 1], np.zeros(k), v[mid + 1:]]
    return t[0] + dt * np.arange(len(v2)), v2


def extend_third_stop(t_s, v_mps, extra_s: float = THIRD_STOP_EXTRA_S) -> tuple[np.ndarray, np.ndarray]:
    """The paper's eco-heating profile: the third stop made ``extra_s`` longer."""
    return extend_stop(t_s, v_mps, 2, extra_s)


def eco_heating_profile(t_s, v_mps, extra_s: float = THIRD_STOP_EXTRA_S):
    """Third stop extended; with fewer than 3 stops the last one (none: unchanged), and a note."""
    n = len(find_stops(t_s, v_mps))
    if n >= 3:
        return extend_third_stop(t_s, v_mps, extra_s), "third stop extended"
    if n >= 1:
        return extend_stop(t_s, v_mps, n - 1, extra_s), f"only {n} stop(s): the last one extended"
    return (np.asarray(t_s, float), np.asarray(v_mps, float)), "no stop: profile unchanged"
