"""The tick loop and the one way to run a trip through it.

Per tick: ``source.read`` -> ``AdvisoryStack.step`` -> ``source.apply`` -> trip meter -> tick log
-> sinks. ``TickLoop.run`` runs it free (as fast as the CPU allows: headless simulate, experiments,
replay); the server's ``Runtime`` is a ``TickLoop`` with a paced clock, a thread and websocket
frames (its hooks ``_begin_tick`` / ``_end_tick`` / ``_pace``), so the tablet sees the very loop
the experiments measure.

``run_trip(params)`` builds the stack and the source of a run's parameters (its key) and runs it;
``simulate_profile`` is the same for a target profile, with the plant's trace kept.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ecoheat_core.heating.registry import make_heating
from ecoheat_core.loop.contracts import GroundTruth, Sink, Source
from ecoheat_core.loop.corridor import CorridorSource
from ecoheat_core.loop.params import RunParams, SourceUnavailable, params_from_header
from ecoheat_core.loop.scenarios import Scenario, load_scenario
from ecoheat_core.loop.sources import ReplaySource, SimSource
from ecoheat_core.loop.summary import TripMeter, plant_truth
from ecoheat_core.loop.ticklog import TickLogWriter, max_abs_diff, to_jsonable
from ecoheat_core.params import ParamError
from ecoheat_core.rates import TICK_HZ, TICK_S
from ecoheat_core.stack import AdvisoryStack, PlannerPreview, ProfilePreview
from ecoheat_core.types import TickOutput
from ecoheat_core.vehicle.params import load_vehicle_variant


# ---------------------------------------------------------------- building a run
def make_stack(params: RunParams, *, heating=None, timer=None) -> tuple[AdvisoryStack, Scenario]:
    """The stack a run's parameters ask for, and its scenario. ``heating``: a controller object
    instead of ``params.heating`` (identification drives; such a run is not replayable from its
    parameters). ``timer``: the server's clock, timing planner and MPC into diagnostics only."""
    scenario = load_scenario(params)
    if scenario.profile is not None:
        preview_source = ProfilePreview(*scenario.profile)
    else:
        preview_source = PlannerPreview(scenario.planner_factory())
    if heating is None:
        beta = None if params.heating_beta is None else (params.heating_beta_v_mph,
                                                         params.heating_beta)
        try:
            heating = make_heating(params.heating, beta=beta, tsp_c=params.constant_tsp_c,
                                   w_bl_pct=params.constant_w_bl_pct)
        except ValueError as exc:
            raise SourceUnavailable(str(exc)) from None
    ctl = heating
    return AdvisoryStack(preview_source=preview_source, heating=ctl, timer=timer), scenario


def make_sim_source(params: RunParams, scenario: Scenario, *, vehicle_params=None,
                    record_trace: bool = False, end_s: float | None = None) -> Source:
    """The simulated car of a scenario: SUMO in the loop for the corridor, else the plant and
    the driver model on the scenario's advice. The plant: ``vehicle_params``, else the variant
    ``params.vehicle`` names, else the default."""
    if vehicle_params is None and params.vehicle is not None:
        try:
            vehicle_params = load_vehicle_variant(params.vehicle)
        except ParamError as exc:
            raise SourceUnavailable(f"vehicle: {exc}") from None
    if scenario.traffic is not None:
        return CorridorSource(params, scenario.traffic, dt_s=TICK_S,
                              vehicle_params=vehicle_params, record_trace=record_trace,
                              max_trip_s=end_s or scenario.end_s)
    return SimSource(params, dt_s=TICK_S, end_s=end_s if end_s is not None else scenario.end_s,
                     end_position_m=scenario.end_position_m, signals=scenario.signals,
                     vehicle_params=vehicle_params, record_trace=record_trace)


# ---------------------------------------------------------------- the loop
class TickLoop:
    """One run: a source and sinks (``loop.contracts``), a stack, a trip meter, an optional
    tick log. ``state``: idle -> running ->
    finished | stopped | failed; ``error`` says why a run failed (a fault ends the run, never
    the caller)."""

    def __init__(self, *, params: RunParams, stack: AdvisoryStack, source: Source,
                 log_path: str | Path | None = None, tick_hz: float = TICK_HZ,
                 max_ticks: int | None = None, sinks: tuple[Sink, ...] = (), meter: TripMeter | None = None,
                 header_extra: dict | None = None) -> None:
        self.params = params
        self.stack = stack
        self.source = source
        self.dt_s = 1.0 / tick_hz
        self.tick_hz = tick_hz
        self.log_path = Path(log_path) if log_path else None
        self.sinks = tuple(sinks)
        self.max_ticks = max_ticks
        self.header_extra = header_extra or {}
        self.trip = meter or TripMeter(self.dt_s, vehicle=params.vehicle)
        self._stop = threading.Event()
        self.state = "idle"
        self.error: str | None = None
        self.ticks = 0
        self.t_s = 0.0
        self.outputs: list[TickOutput] | None = None  # kept when collect=True (replay, tests)

    def stop(self) -> None:
        self._stop.set()

    # hooks of the paced server loop (no-ops here)
    def _begin_tick(self, k: int) -> None:
        pass

    def _end_tick(self, k: int, inp, out, extra: dict) -> None:
        pass

    def _pace(self) -> None:
        pass

    def _open_log(self):
        if self.log_path is None:
            return None
        extra = dict(self.header_extra)
        initial = self.source.initial_state()
        if initial is not None:
            extra.setdefault("initial_state", initial)
        return TickLogWriter(self.log_path, mode=self.params.mode, tick_hz=self.tick_hz,
                             params=to_jsonable(self.params), extra=extra)

    def run(self, collect: bool = False) -> None:
        """Run to the end of the source (or ``stop()``), in the calling thread."""
        self.state = "running"
        if collect:
            self.outputs = []
        writer = None
        reason = "finished"
        last: TickOutput | None = None
        k = 0
        try:
            writer = self._open_log()  # inside the try: an unwritable log fails the run
            while not self._stop.is_set():
                if self.max_ticks is not None and k >= self.max_ticks:
                    break
                self._begin_tick(k)
                inp = self.source.read(k, k * self.dt_s, last)
                if inp is None:
                    break
                out = self.stack.step(inp)
                self.source.apply(out, inp.t_s)
                extra = self.trip.update(k, inp, out)
                if writer is not None:
                    writer.tick(k, inp, out, extra)
                for sink in self.sinks:
                    sink.tick(k, inp, out, extra)
                if collect:
                    self.outputs.append(out)
                self.ticks, self.t_s, last = k + 1, inp.t_s, out
                self._end_tick(k, inp, out, extra)
                k += 1
                self._pace()
            if self._stop.is_set():
                reason = "stopped"
            self.state = reason
        except Exception as exc:  # a source/plant fault ends the run, never the caller
            self.error = f"{type(exc).__name__}: {exc}"
            self.state = reason = "failed"
        finally:
            try:
                self.source.close(self.t_s)
            except Exception as exc:  # report, the run is over anyway
                self.error = self.error or f"closing the source: {type(exc).__name__}: {exc}"
            for sink in self.sinks:
                try:
                    sink.close(reason)
                except Exception as exc:
                    self.error = self.error or f"closing a sink: {type(exc).__name__}: {exc}"
            if writer is not None:
                writer.close(reason if self.error is None else f"failed: {self.error}")


# ---------------------------------------------------------------- a trip, headless
class TripFailed(RuntimeError):
    """A headless trip ended in a fault (the message has the loop's error)."""


@dataclass
class TripRun:
    """A finished trip: its key, the summary from the recorded signals (plus the plant's truth
    for a simulated car), the source (coupling stats), its ground truth and the plant trace if
    kept (``truth.trace``)."""

    params: RunParams
    summary: dict
    loop: TickLoop
    source: Source
    truth: GroundTruth | None = None

    @property
    def trace(self) -> dict | None:
        return self.truth.trace if self.truth is not None else None


def run_trip(params: RunParams, *, heating=None, vehicle_params=None,
             wrap: Callable[[Source], Source] | None = None,
             log_path: str | Path | None = None, sinks: tuple = (), record_trace: bool = False,
             end_s: float | None = None, collect: bool = False,
             eta: float | None = None) -> TripRun:
    """One trip through the loop, free-running. Raises ``SourceUnavailable`` (cannot be set up)
    or ``TripFailed`` (a fault during the run). ``wrap``: a source around the simulated car
    (the server's CAN path). The summary carries ``ambient_c``, ``heating``, ``seed``; a
    simulated car adds ``plant_truth`` (ground truth for evaluation)."""
    stack, scenario = make_stack(params, heating=heating)
    source = make_sim_source(params, scenario, vehicle_params=vehicle_params,
                             record_trace=record_trace, end_s=end_s)
    if wrap is not None:
        source = wrap(source)
    meter = TripMeter(TICK_S, vehicle=params.vehicle, eta=eta) if eta is not None else None
    loop = TickLoop(params=params, stack=stack, source=source, log_path=log_path, sinks=sinks,
                    meter=meter)
    loop.run(collect=collect)
    if loop.state == "failed":
        raise TripFailed(loop.error)
    summary = loop.trip.summary()
    name = getattr(stack.heating, "name", None) if heating is not None else params.heating
    summary.update({"ambient_c": params.ambient_c, "heating": name or type(heating).__name__,
                    "driving": params.driving, "scenario": params.scenario, "seed": params.seed})
    truth = source.truth()
    if truth is not None:
        if truth.trace is not None:
            summary["plant_truth"] = plant_truth(truth.trace, TICK_S)
        summary["hvac_rejected_commands"] = truth.hvac_rejected
    if log_path is not None:
        summary["tick_log"] = str(log_path)
    return TripRun(params=params, summary=summary, loop=loop, source=source, truth=truth)


# ---------------------------------------------------------------- replay
IGNORED_IN_REPLAY = ("timing_s",)  # diagnostics keys that measure wall time, not behaviour


def _comparable(out: TickOutput) -> dict:
    d = to_jsonable(out)
    diag = d.get("diagnostics")
    if isinstance(diag, dict):
        d["diagnostics"] = {k: v for k, v in diag.items() if k not in IGNORED_IN_REPLAY}
    return d


class ReplayResult:
    """Outcome of ``replay_ticklog``: ticks run and the worst output difference vs the log."""

    def __init__(self, *, ticks: int, max_diff: float, where: str, log_error: str | None,
                 out_path: Path | None, runtime: TickLoop, summary: dict) -> None:
        self.ticks = ticks
        self.max_diff = max_diff
        self.where = where  # field of the worst difference ("" when identical)
        self.log_error = log_error  # truncation/corruption of the input log, if any
        self.out_path = out_path
        self.runtime = runtime
        self.summary = summary

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "max_abs_diff": self.max_diff, "where": self.where,
                "log_error": self.log_error,
                "out_path": str(self.out_path) if self.out_path else None,
                "run_state": self.runtime.state, "run_error": self.runtime.error}


def replay_ticklog(log, *, out_path: str | Path | None = None, sinks: tuple = ()) -> ReplayResult:
    """Run the recorded inputs of ``log`` through a fresh stack built from its header, as fast as
    possible, and compare every output with the recorded one: exact (floats round-trip through
    JSON), except wall-time measurements (``IGNORED_IN_REPLAY``). The trip summary is the loop's
    own, from the recorded signals and the replayed outputs."""
    params = params_from_header(log.header)
    stack, _ = make_stack(params)
    rt = TickLoop(params=dataclasses.replace(params, mode="replay"), stack=stack,
                  source=ReplaySource(log), log_path=out_path, sinks=sinks,
                  tick_hz=float(log.header.get("tick_hz") or TICK_HZ))
    rt.run(collect=True)
    worst, where = 0.0, ""
    for rec, out in zip(log.ticks, rt.outputs or []):
        d, w = max_abs_diff(_comparable(rec.output), _comparable(out))
        if d > worst:
            worst, where = d, f"tick {rec.k}: {w}"
    if rt.outputs is not None and len(rt.outputs) != len(log.ticks):
        worst, where = math.inf, f"replayed {len(rt.outputs)} of {len(log.ticks)} ticks"
    try:
        summary = rt.trip.summary()
        summary.update({"ambient_c": params.ambient_c, "heating": params.heating,
                        "driving": params.driving, "scenario": params.scenario,
                        "seed": params.seed})
    except ValueError:
        summary = {}
    return ReplayResult(ticks=len(rt.outputs or []), max_diff=worst, where=where,
                        log_error=log.error, out_path=Path(out_path) if out_path else None,
                        runtime=rt, summary=summary)


# ---------------------------------------------------------------- a profile, with the plant's trace
@dataclass
class SimResult:
    summary: dict
    trace: dict
    ledger: dict = field(default_factory=dict)
    final: dict = field(default_factory=dict)
    run: TripRun | None = None


def profile_params(t_s, v_mps, *, ambient_c: float, heating: str = "constant", seed: int = 0,
                   label: str | None = None, beta=None, **kw) -> RunParams:
    """The run parameters of a profile trip (the profile carried in them: a trip's key).
    ``beta``: a ``BetaTable`` other than the calibrated file's, carried too."""
    if beta is not None and heating != "constant":
        kw.update(heating_beta_v_mph=tuple(float(x) for x in beta.v_mph),
                  heating_beta=tuple(float(x) for x in beta.beta))
    return RunParams(scenario="profile", ambient_c=float(ambient_c), heating=heating,
                     seed=int(seed), profile=label,
                     profile_t_s=tuple(float(x) for x in t_s),
                     profile_v_mps=tuple(float(x) for x in v_mps), **kw)


class _OnControl(Sink):
    """Sink calling ``fn(state, preview, hvac)`` at each planning instant."""

    def __init__(self, fn) -> None:
        self.fn = fn

    def tick(self, k, inp, out, extra) -> None:
        if out.diagnostics.get("replanned"):
            self.fn(inp.vehicle, out.preview, out.hvac)

    def close(self, reason) -> None:
        pass


def simulate_profile(t_s, v_mps, *, ambient_c: float, heating="constant", seed: int = 0,
                     coolant0_c: float | None = None, cabin0_c: float | None = None,
                     soc0: float | None = None, params=None, duration_s: float | None = None,
                     on_control=None, log_path: str | Path | None = None,
                     label: str | None = None, beta=None) -> SimResult:
    """Drive a target profile through the loop (driver model + plant at 10 Hz, the stack's
    heating controller at 1 Hz on the profile's preview) and keep the plant's trace.

    ``heating``: a mode name (``heating.registry``) or a controller object. ``params``: plant
    parameters other than the calibrated file (thermal calibration only)."""
    name = heating if isinstance(heating, str) else "constant"
    rp = profile_params(t_s, v_mps, ambient_c=ambient_c, heating=name, seed=seed, label=label,
                        coolant0_c=coolant0_c, cabin0_c=cabin0_c, soc0=soc0, beta=beta)
    sinks = (_OnControl(on_control),) if on_control is not None else ()
    run = run_trip(rp, heating=None if isinstance(heating, str) else heating,
                   vehicle_params=params, record_trace=True, end_s=duration_s, sinks=sinks,
                   log_path=log_path)
    trace = {c: np.asarray(v) for c, v in run.trace.items()}
    return SimResult(summary=run.summary, trace=trace, ledger=run.truth.ledger,
                     final=run.truth.final, run=run)
