"""The tick loop: one loop for sim / replay / live, differing only in clock and input source.

The loop runs in its own thread (never on the asyncio event loop), so no websocket client can
delay a tick. Per tick: source -> ``AdvisoryStack.step`` -> tick log -> frame callback. The frame
callback must not block (the broadcaster hands the frame to the event loop and returns).

Clocks: ``PacedClock(speedup)`` sleeps to a fixed schedule (real time / speedup), measuring the
wake-up lateness (jitter); ``FreeClock`` never sleeps (headless replay, tests).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ecoheat_core.heating.registry import HEATING_MODES
from ecoheat_core.stack import AdvisoryStack, PlannerPreview, ProfilePreview
from ecoheat_core.types import TickInput, TickOutput

from ecoheat_server.sources import (LiveSource, ReplaySource, RunParams, Scenario,
                                    SimSource, SourceUnavailable, load_scenario)
from ecoheat_server.ticklog import TickLog, TickLogWriter, to_jsonable

TICK_HZ = 10.0  # plant and frame rate
FRAME_HZ = 10.0  # websocket frames per wall-clock second, whatever the speedup
SIGNALS_SHOWN = 3  # next intersections in a frame
FRAME_PREVIEW_MAX_S = 60.0  # the tablet shows 35 s; a planner's plan may reach the trip's end
JITTER_WINDOW = 600  # ticks kept for the status percentiles (60 s at 10 Hz)


# ---------------------------------------------------------------- clocks
class PacedClock:
    """Ticks on a fixed wall-clock schedule: tick k is due at ``t0 + k * dt / speedup``.
    When the loop falls more than one period behind it re-anchors (skips wall time, never sim
    time) instead of bursting to catch up; such ticks are counted as overruns."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError("speedup must be a positive number")
        self.speedup = speedup
        self._t0: float | None = None
        self._k = 0
        self.overruns = 0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._k = 0

    def wait_next(self, dt_s: float, stop: threading.Event) -> float:
        """Sleep until the next tick is due; return its lateness in s (>= 0)."""
        assert self._t0 is not None
        self._k += 1
        period = dt_s / self.speedup
        due = self._t0 + self._k * period
        now = time.perf_counter()
        if due - now > 0:
            stop.wait(due - now)
        now = time.perf_counter()
        late = now - due
        if late > period:
            self.overruns += 1
            self._t0, self._k = now, 0
        return max(late, 0.0)


class FreeClock:
    """No pacing: as fast as the CPU allows (headless replay)."""

    speedup = math.inf
    overruns = 0

    def start(self) -> None:
        pass

    def wait_next(self, dt_s: float, stop: threading.Event) -> float:
        return 0.0


# ---------------------------------------------------------------- trip figures
class TripMeter:
    """Trip totals from the car's own signals (what CAN gives, so live mode gets them too):
    fuel energy from MAF and lambda (``energy.fuel_rate_gps`` x LHV, rate held over each tick),
    the paper's SOC-corrected ``E_eq``, distance. Non-finite samples are skipped and counted."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self.fuel_j = 0.0
        self.soc0: float | None = None
        self.x0_m: float | None = None
        self.e_eq_j = 0.0
        self.distance_m = 0.0
        self.bad_samples = 0

    def update(self, k: int, v) -> dict:
        from ecoheat_core import energy

        ok = all(isinstance(x, (int, float)) and math.isfinite(x)
                 for x in (v.maf_gps, v.lambda_ratio, v.soc, v.position_m)) and v.lambda_ratio > 0
        if not ok or not v.valid:
            self.bad_samples += 1
        else:
            if self.soc0 is None:
                self.soc0, self.x0_m = v.soc, v.position_m
            if k > 0:  # the tick-k signals describe the step that just ended
                rate_gps = float(energy.fuel_rate_gps(v.maf_gps, v.lambda_ratio))
                self.fuel_j += rate_gps * 1e-3 * energy.LHV_J_PER_KG * self.dt_s
            self.e_eq_j = energy.e_eq_j(self.fuel_j, self.soc0, v.soc)
            self.distance_m = v.position_m - self.x0_m
        return {"fuel_j": self.fuel_j, "e_eq_j": self.e_eq_j, "distance_m": self.distance_m,
                "bad_samples": self.bad_samples}


# ---------------------------------------------------------------- stack factory
def make_stack(params: RunParams) -> tuple[AdvisoryStack, Scenario]:
    """The stack a run's parameters ask for, and its scenario (profile, signals, end).
    Raises ``SourceUnavailable`` with a clear message when a part is not built yet."""
    if params.heating not in HEATING_MODES:
        raise SourceUnavailable(f"unknown heating {params.heating!r} "
                                f"(known: {', '.join(HEATING_MODES)})")
    scenario = load_scenario(params)
    if scenario.profile is not None:
        preview_source = ProfilePreview(*scenario.profile)
    else:
        preview_source = PlannerPreview(scenario.planner_factory())
    from ecoheat_core.heating.registry import make_heating

    try:
        heating = make_heating(params.heating)
    except ValueError as exc:  # an unknown heating mode
        raise SourceUnavailable(f"{exc}; use --heating constant") from None
    return AdvisoryStack(preview_source=preview_source, heating=heating,
                         timer=time.perf_counter), scenario


def make_source(params: RunParams, *, scenario: Scenario | None = None,
                replay_log: TickLog | None = None):
    """The input source of ``params.mode`` (sim needs the run's scenario)."""
    if params.mode == "sim":
        scenario = scenario or load_scenario(params)
        if scenario.traffic is not None:  # the corridor: SUMO traffic and the ego in the loop
            from ecoheat_server.corridor_source import CorridorSource

            return CorridorSource(params, scenario.traffic, dt_s=1.0 / TICK_HZ,
                                  max_trip_s=scenario.end_s)
        return SimSource(params, dt_s=1.0 / TICK_HZ, end_s=scenario.end_s,
                         end_position_m=scenario.end_position_m, signals=scenario.signals)
    if params.mode == "replay":
        if replay_log is None:
            raise SourceUnavailable("replay mode needs a tick log (--replay LOG)")
        return ReplaySource(replay_log)
    if params.mode == "live":
        return LiveSource(params)
    raise SourceUnavailable(f"unknown mode {params.mode!r} (known: sim, replay, live)")


def params_from_header(header: dict, *, mode: str = "replay", speedup: float = 1.0) -> RunParams:
    """Run parameters of a recorded log (the stack is rebuilt from them)."""
    p = dict(header.get("params") or {})
    known = set(RunParams.__dataclass_fields__)
    unknown = sorted(set(p) - known)
    if unknown:
        raise SourceUnavailable(f"tick log header has unknown parameter {unknown[0]!r}")
    p["mode"] = mode
    p["speedup"] = speedup
    return RunParams(**p)


# ---------------------------------------------------------------- frames
def _num(x: float | None, nd: int = 3) -> float | None:
    """JSON-safe number: NaN/inf -> null (JSON.parse refuses NaN)."""
    if x is None or not isinstance(x, (int, float)) or not math.isfinite(x):
        return None
    return round(float(x), nd)


def build_frame(*, seq: int, mode: str, inp: TickInput, out: TickOutput, extra: dict,
                tick_unix_s: float) -> dict:
    """The websocket frame of one tick (format: docs/wire-format.md). SI units."""
    v = inp.vehicle
    t = inp.t_s
    p = out.preview
    # preview resampled at 1 s from "now" to the end of the plan (>= 30 s ahead at 1 Hz replans)
    n_ahead = max(int(math.floor(min(p.t0_s + p.horizon_s() - t, FRAME_PREVIEW_MAX_S) + 1e-9)), 0)
    preview = [{"t_s": _num(t + i), "v_mps": _num(p.speed_at(t + i))} for i in range(n_ahead + 1)]
    windows = {ip.intersection_id: ip for ip in p.intersections}
    signals = []
    spats = inp.v2i.spat if inp.v2i is not None else ()
    for s in sorted(spats, key=lambda s: s.position_m):
        dist = s.position_m - v.position_m
        if not dist > 0:
            continue  # behind the car
        plan = windows.get(s.intersection_id)
        win = plan.window if plan is not None else None
        signals.append({
            "id": s.intersection_id, "distance_m": _num(dist, 1), "state": s.state,
            "time_to_change_s": _num(s.time_to_change_s - (t - s.t_s), 2),
            "strategy": plan.strategy if plan is not None else None,
            "green_window": None if win is None else {"start_s": _num(win.start_s, 2),
                                                      "end_s": _num(win.end_s, 2)},
        })
        if len(signals) >= SIGNALS_SHOWN:
            break
    h = out.hvac
    reasons = list(out.diagnostics.get("reasons", ())) if isinstance(out.diagnostics, dict) else []
    return {
        "type": "advisory", "seq": seq, "mode": mode, "t_s": _num(t),
        "tick_unix_s": round(tick_unix_s, 6),
        "speed_mps": _num(v.speed_mps), "advised_mps": _num(p.speed_at(t)),
        "position_m": _num(v.position_m, 1),
        "preview": preview, "preview_valid": bool(p.valid), "strategy": p.strategy,
        "signals": signals,
        "hvac": {"tsp_c": _num(h.tsp_c, 2), "w_bl_pct": _num(h.w_bl_pct, 1), "mode": h.mode,
                 "valid": bool(h.valid), "reason": h.reason},
        "coolant_c": _num(v.coolant_c, 2), "cabin_c": _num(v.cabin_c, 2),
        "ambient_c": _num(v.ambient_c, 2), "soc": _num(v.soc, 4), "engine_on": bool(v.engine_on),
        "trip": {key: _num(val, 1) for key, val in extra.items()},
        "valid": bool(out.valid), "reasons": reasons,
    }


# ---------------------------------------------------------------- the loop
class Runtime:
    """One run: a source, a stack, a clock, a tick log; ``start()`` spawns the tick thread.

    ``on_frame(frame: dict)`` is called from the tick thread at <= ``FRAME_HZ`` wall-clock rate;
    it must return quickly. ``state``: idle -> running -> finished | stopped | failed."""

    def __init__(self, *, params: RunParams, stack: AdvisoryStack, source, clock,
                 log_path: str | Path | None, on_frame: Callable[[dict], None] | None = None,
                 tick_hz: float = TICK_HZ, max_ticks: int | None = None,
                 frame_hz: float = FRAME_HZ, sinks: tuple = ()) -> None:
        self.params = params
        self.stack = stack
        self.source = source
        self.clock = clock
        self.dt_s = 1.0 / tick_hz
        self.tick_hz = tick_hz
        self.log_path = Path(log_path) if log_path else None
        self.on_frame = on_frame
        self.sinks = tuple(sinks)  # e.g. RerunSink: tick(k, inp, out, extra), close(reason)
        self.max_ticks = max_ticks
        # frames on tick counts, not on measured wall time (jitter must not drop frames):
        # every n-th tick so that frames stay <= frame_hz at this clock's speedup
        speedup = getattr(clock, "speedup", 1.0)
        ticks_per_frame = tick_hz * speedup / frame_hz if frame_hz > 0 else 1.0
        self._frame_every = max(1, math.ceil(ticks_per_frame - 1e-9)) \
            if math.isfinite(ticks_per_frame) else 1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.state = "idle"
        self.error: str | None = None
        self.ticks = 0
        self.seq = 0
        self.t_s = 0.0
        self.outputs: list[TickOutput] | None = None  # kept when collect=True (replay, tests)
        self.jitter_s: collections.deque[float] = collections.deque(maxlen=JITTER_WINDOW)
        self.step_s: collections.deque[float] = collections.deque(maxlen=JITTER_WINDOW)
        self.tick_wall_s: collections.deque[float] = collections.deque(maxlen=JITTER_WINDOW)
        self.last_solve_s: float | None = None  # duration of the last replanning step
        self.last_timing_s: dict[str, float] = {}  # planner / heating share of it
        self.last_frame: dict | None = None
        self.frame_errors = 0
        self.trip = TripMeter(self.dt_s)
        self.last_frame_error: str | None = None

    # -- control
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="ecoheat-tick", daemon=True)
        self.state = "running"
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- the loop
    def run(self, collect: bool = False) -> None:
        """Run to the end of the source (or ``stop()``), in the calling thread."""
        self.state = "running"
        if collect:
            self.outputs = []
        writer = None
        reason = "finished"
        last: TickOutput | None = None
        k = 0
        apply = getattr(self.source, "apply", None)
        try:
            if self.log_path is not None:  # inside the try: an unwritable log fails the run
                writer = TickLogWriter(self.log_path, mode=self.params.mode,
                                       tick_hz=self.tick_hz, params=to_jsonable(self.params))
            self.clock.start()
            while not self._stop.is_set():
                if self.max_ticks is not None and k >= self.max_ticks:
                    break
                tick_unix_s = time.time()
                t0 = time.perf_counter()
                self.tick_wall_s.append(t0)
                inp = self.source.read(k, k * self.dt_s, last)
                if inp is None:
                    break
                out = self.stack.step(inp)
                if apply is not None:
                    apply(out, inp.t_s)
                t1 = time.perf_counter()
                self.step_s.append(t1 - t0)
                if out.diagnostics.get("replanned"):
                    self.last_solve_s = t1 - t0
                    self.last_timing_s = out.diagnostics.get("timing_s") or {}
                extra = self.trip.update(k, inp.vehicle)
                if writer is not None:
                    writer.tick(k, inp, out, extra)
                for sink in self.sinks:
                    sink.tick(k, inp, out, extra)
                if collect:
                    self.outputs.append(out)
                self.ticks, self.t_s, last = k + 1, inp.t_s, out
                if self.on_frame is not None and k % self._frame_every == 0:
                    self.seq += 1
                    try:
                        frame = build_frame(seq=self.seq, mode=self.params.mode, inp=inp,
                                            out=out, extra=extra, tick_unix_s=tick_unix_s)
                        self.last_frame = frame
                        self.on_frame(frame)
                    except Exception as exc:  # a frame bug must not stop the car's tick
                        self.frame_errors += 1
                        self.last_frame_error = f"{type(exc).__name__}: {exc}"
                k += 1
                self.jitter_s.append(self.clock.wait_next(self.dt_s, self._stop))
            if self._stop.is_set():
                reason = "stopped"
            self.state = reason
        except Exception as exc:  # a source/plant fault ends the run, never the server
            self.error = f"{type(exc).__name__}: {exc}"
            self.state = reason = "failed"
        finally:
            close = getattr(self.source, "close", None)
            if close is not None:
                try:
                    close(self.t_s)
                except Exception as exc:  # report, the run is over anyway
                    self.error = self.error or f"closing the source: {type(exc).__name__}: {exc}"
            for sink in self.sinks:
                try:
                    sink.close(reason)
                except Exception as exc:
                    self.error = self.error or f"closing a sink: {type(exc).__name__}: {exc}"
            if writer is not None:
                writer.close(reason if self.error is None else f"failed: {self.error}")

    # -- figures for /api/status
    def stats(self) -> dict:
        def pct(xs, q):
            if not xs:
                return None
            s = sorted(xs)
            return s[min(len(s) - 1, int(math.ceil(q * len(s))) - 1)]

        jit = list(self.jitter_s)
        steps = list(self.step_s)
        walls = list(self.tick_wall_s)
        rate = (len(walls) - 1) / (walls[-1] - walls[0]) if len(walls) > 2 and walls[-1] > walls[0] \
            else None
        ms = lambda x: None if x is None else round(x * 1e3, 3)  # noqa: E731
        return {
            "state": self.state, "error": self.error, "ticks": self.ticks, "t_s": round(self.t_s, 3),
            "seq": self.seq, "overruns": self.clock.overruns,
            "measured_tick_hz": None if rate is None else round(rate, 2),
            "jitter_ms_p50": ms(pct(jit, 0.5)), "jitter_ms_p99": ms(pct(jit, 0.99)),
            "jitter_ms_max": ms(max(jit) if jit else None),
            "step_ms_p99": ms(pct(steps, 0.99)), "last_solve_ms": ms(self.last_solve_s),
            "last_preview_solve_ms": ms(self.last_timing_s.get("preview")),
            "last_heating_solve_ms": ms(self.last_timing_s.get("heating")),
            "frame_errors": self.frame_errors, "last_frame_error": self.last_frame_error,
            "sink_errors": {type(x).__name__: x.error for x in self.sinks if getattr(x, "error", None)},
            "log_path": str(self.log_path) if self.log_path else None,
        }


# ---------------------------------------------------------------- headless replay
class ReplayResult:
    """Outcome of ``replay_ticklog``: ticks run and the worst output difference vs the log."""

    def __init__(self, *, ticks: int, max_diff: float, where: str, log_error: str | None,
                 out_path: Path | None, runtime: Runtime) -> None:
        self.ticks = ticks
        self.max_diff = max_diff
        self.where = where  # field of the worst difference ("" when identical)
        self.log_error = log_error  # truncation/corruption of the input log, if any
        self.out_path = out_path
        self.runtime = runtime

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "max_abs_diff": self.max_diff, "where": self.where,
                "log_error": self.log_error,
                "out_path": str(self.out_path) if self.out_path else None,
                "run_state": self.runtime.state, "run_error": self.runtime.error}


IGNORED_IN_REPLAY = ("timing_s",)  # diagnostics keys that measure wall time, not behaviour


def _comparable(out: TickOutput) -> dict:
    d = to_jsonable(out)
    diag = d.get("diagnostics")
    if isinstance(diag, dict):
        d["diagnostics"] = {k: v for k, v in diag.items() if k not in IGNORED_IN_REPLAY}
    return d


def replay_ticklog(log: TickLog, *, out_path: str | Path | None = None,
                   sinks: tuple = ()) -> ReplayResult:
    """Run the recorded inputs of ``log`` through a fresh stack built from its header, as fast as
    possible, and compare every output with the recorded one: exact (floats round-trip through
    JSON), except wall-time measurements (``IGNORED_IN_REPLAY``), which are left out."""
    import dataclasses

    from ecoheat_server.ticklog import max_abs_diff

    params = params_from_header(log.header)
    stack, _ = make_stack(params)
    rt = Runtime(params=dataclasses.replace(params, mode="replay"), stack=stack,
                 source=ReplaySource(log), clock=FreeClock(), log_path=out_path, on_frame=None,
                 sinks=sinks)
    rt.run(collect=True)
    worst, where = 0.0, ""
    for rec, out in zip(log.ticks, rt.outputs or []):
        d, w = max_abs_diff(_comparable(rec.output), _comparable(out))
        if d > worst:
            worst, where = d, f"tick {rec.k}: {w}"
    if rt.outputs is not None and len(rt.outputs) != len(log.ticks):
        worst, where = math.inf, f"replayed {len(rt.outputs)} of {len(log.ticks)} ticks"
    return ReplayResult(ticks=len(rt.outputs or []), max_diff=worst, where=where,
                        log_error=log.error, out_path=Path(out_path) if out_path else None,
                        runtime=rt)
