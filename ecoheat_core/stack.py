"""The one entry point of the advisory brain: ``AdvisoryStack.step(TickInput) -> TickOutput``.

Called at the plant rate (10 Hz). The preview source (speed advice) and the heating controller run
at the planning rate (1 Hz, the paper's dt): between planning instants the last plan is held.
Time is data: the schedule follows ``TickInput.t_s``; nothing here reads a clock, so a run and its
replay give identical outputs.

Plug-in objects (duck-typed, see the Protocols):
- preview source: ``ProfilePreview`` (a nominal speed profile, the baseline driver's advice) or
  ``PlannerPreview`` wrapping the EAD planner ``planner.plan(t_s, position_m, speed_mps, v2i)``;
- heating controller: ``ConstantHeating`` or the eco-heating MPC, ``.command(state, preview)``.
A fault in either (exception, NaN, empty plan) or a stale/invalid vehicle input never raises: the
output degrades to a flagged fallback (``valid=False`` + reason; baseline heating, held-speed
advice).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from ecoheat_core.checks import finite
from ecoheat_core.heating.constant import baseline_command
from ecoheat_core.preview import (  # the horizons' reasons there
    FALLBACK_PREVIEW_S,
    PROFILE_PREVIEW_S,
)
from ecoheat_core.profiles import ProfileTarget, preview_from_profile
from ecoheat_core.rates import PLAN_PERIOD_S  # planner and MPC rate: the paper's dt
from ecoheat_core.types import (
    HvacCommand,
    SpeedPreview,
    TickInput,
    TickOutput,
    VehicleState,
)

MAX_INPUT_AGE_S = 0.5  # vehicle state older than this (5 ticks at 10 Hz) is stale
_T_EPS_S = 1e-6  # float slack on the planning schedule (t_s is k * 0.1 in floating point)


class PreviewSource(Protocol):
    """``preview`` runs at the planning rate; an optional ``observe(inp)`` runs every tick
    (e.g. to feed V2I detector events to a queue estimator)."""

    name: str

    def preview(self, inp: TickInput) -> SpeedPreview:
        """Speed advice from ``inp.t_s`` on (absolute times, m/s)."""
        ...


class HeatingController(Protocol):
    def command(self, state: VehicleState, preview: SpeedPreview | None = None) -> HvacCommand:
        ...


class ProfilePreview:
    """Advice taken from a time-indexed speed profile (``t_s`` ascending, ``v_mps`` >= 0).

    Uses ``ecoheat_core.profiles.preview_from_profile``: one definition of "the preview of a
    profile"."""

    name = "profile"

    def __init__(self, t_s: Sequence[float], v_mps: Sequence[float], *,
                 horizon_s: float = PROFILE_PREVIEW_S, dt_s: float = PLAN_PERIOD_S) -> None:
        if len(t_s) != len(v_mps) or len(t_s) < 2:
            raise ValueError("profile needs matching t_s and v_mps arrays with >= 2 points")
        self.t_s = t_s
        self.v_mps = v_mps
        self.horizon_s = horizon_s
        self.dt_s = dt_s
        self._target = None  # the sim's interpolator, built once (the profile does not change)

    @property
    def end_s(self) -> float:
        return float(self.t_s[-1])

    def preview(self, inp: TickInput) -> SpeedPreview:
        if self._target is None:
            self._target = ProfileTarget(self.t_s, self.v_mps)
        return preview_from_profile(self.t_s, self.v_mps, inp.t_s, horizon_s=self.horizon_s,
                                    dt_s=self.dt_s, target=self._target)


class PlannerPreview:
    """Adapter for the EAD planner: ``planner.plan(t_s, position_m, speed_mps, v2i)``; a planner
    with ``observe(v2i)`` (its queue estimator) is fed every tick's V2I frame."""

    name = "ead"

    def __init__(self, planner) -> None:
        self.planner = planner

    def observe(self, inp: TickInput) -> None:
        observe = getattr(self.planner, "observe", None)
        if observe is not None and inp.v2i is not None:
            observe(inp.v2i)

    def preview(self, inp: TickInput) -> SpeedPreview:
        v = inp.vehicle
        return self.planner.plan(inp.t_s, v.position_m, v.speed_mps, inp.v2i)


def check_vehicle(inp: TickInput, max_age_s: float = MAX_INPUT_AGE_S) -> str:
    """Empty string when the vehicle input is usable, else the reason it is not."""
    v = inp.vehicle
    if not v.valid:
        return "vehicle state flagged invalid"
    if not finite(inp.t_s, v.t_s, v.speed_mps, v.coolant_c, v.cabin_c, v.position_m):
        return "vehicle state has non-finite values"
    age_s = inp.t_s - v.t_s
    if age_s > max_age_s:
        return f"vehicle state stale ({age_s:.2f} s old)"
    if age_s < -max_age_s:
        return f"vehicle state from the future ({-age_s:.2f} s ahead)"
    if v.speed_mps < -0.5:
        return f"negative speed {v.speed_mps:.2f} m/s"
    return ""


def check_preview(p: object) -> str:
    if not isinstance(p, SpeedPreview):
        return f"preview source returned {type(p).__name__}, not SpeedPreview"
    if not p.v_mps:
        return "empty preview"
    if not (finite(p.t0_s, p.dt_s) and p.dt_s > 0):
        return "preview has a bad time base"
    if not (finite(*p.v_mps) and min(p.v_mps) >= 0.0):
        return "preview has non-finite or negative speeds"
    if not p.valid:
        return p.reason or "preview flagged invalid"
    return ""


def check_hvac(c: object) -> str:
    if not isinstance(c, HvacCommand):
        return f"heating controller returned {type(c).__name__}, not HvacCommand"
    if not finite(c.tsp_c, c.w_bl_pct):
        return "HVAC command has non-finite values"
    if not c.valid:
        return c.reason or "HVAC command flagged invalid"
    return ""


def fallback_preview(t_s: float, speed_mps: float, reason: str,
                     horizon_s: float = FALLBACK_PREVIEW_S, dt_s: float = PLAN_PERIOD_S) -> SpeedPreview:
    """Conservative advice: hold the current speed (0 if unknown), flagged invalid."""
    v = max(speed_mps, 0.0) if finite(speed_mps) else 0.0
    n = int(round(horizon_s / dt_s)) + 1
    return SpeedPreview(t0_s=t_s, dt_s=dt_s, v_mps=(v,) * n, strategy="none", valid=False,
                        reason=reason)


def fallback_hvac(t_s: float, reason: str) -> HvacCommand:
    """The baseline HVAC inputs, flagged invalid, mode ``fallback`` (``constant.baseline_command``)."""
    return baseline_command(t_s, reason)


class AdvisoryStack:
    """Preview source + heating controller, scheduled on ``t_s``.

    ``step`` replans when ``t_s`` reached the next planning instant (first tick, then every
    ``plan_period_s``); otherwise it returns the held plan, re-validated against the current
    input. ``diagnostics``: ``replanned`` (bool), ``plan_t_s``, ``reasons`` (list of str)."""

    def __init__(self, *, preview_source: PreviewSource, heating: HeatingController,
                 plan_period_s: float = PLAN_PERIOD_S, max_input_age_s: float = MAX_INPUT_AGE_S,
                 horizon_s: float = FALLBACK_PREVIEW_S,
                 timer: Callable[[], float] | None = None) -> None:
        """``timer``: optional monotonic clock (s) injected by the runtime to time the planner
        and the heating controller; the figures go to ``diagnostics["timing_s"]`` and are the
        only non-deterministic part of an output (replay comparisons ignore them)."""
        if not plan_period_s > 0:
            raise ValueError("plan_period_s must be > 0")
        self.preview_source = preview_source
        self.heating = heating
        self.plan_period_s = plan_period_s
        self.max_input_age_s = max_input_age_s
        self.horizon_s = horizon_s
        self.timer = timer
        self.reset()

    def reset(self) -> None:
        self._plan_t_s: float | None = None
        self._preview: SpeedPreview | None = None
        self._hvac: HvacCommand | None = None
        self._plan_reasons: list[str] = []
        self._timing_s: dict[str, float] = {}
        self._heating_diag: dict = {}

    # the heating controller's internals worth recording (deterministic ones: no wall time)
    HEATING_DIAG_KEYS = ("beta", "p_dahp_targ_w", "p_dahp_pred_w", "iterations", "status", "fallback")

    def _controller_internals(self) -> dict:
        diag = getattr(self.heating, "diagnostics", None)
        if diag is None:
            return {}
        try:
            d = diag()
            return {k: d[k] for k in self.HEATING_DIAG_KEYS if k in d}
        except Exception:  # diagnostics must never cost the tick
            return {}

    def _due(self, t_s: float) -> bool:
        if self._plan_t_s is None or not finite(t_s):
            return True
        # t_s going backwards (a new session fed into an old stack) restarts the schedule
        return t_s < self._plan_t_s or t_s - self._plan_t_s >= self.plan_period_s - _T_EPS_S

    def _plan(self, inp: TickInput, input_reason: str) -> None:
        t = inp.t_s if finite(inp.t_s) else (self._plan_t_s or 0.0)
        reasons: list[str] = []
        if input_reason:
            preview = fallback_preview(t, inp.vehicle.speed_mps, input_reason, self.horizon_s)
            hvac = fallback_hvac(t, input_reason)
            reasons.append(input_reason)
        else:
            tick = self.timer
            t0 = tick() if tick else 0.0
            try:
                preview = self.preview_source.preview(inp)
                why = check_preview(preview)
            except Exception as exc:  # a planner fault must not stop the tick
                preview, why = None, f"preview source error: {type(exc).__name__}: {exc}"
            if why:
                reasons.append(why)
                preview = fallback_preview(t, inp.vehicle.speed_mps, why, self.horizon_s)
            t1 = tick() if tick else 0.0
            try:
                hvac = self.heating.command(inp.vehicle, preview)
                why = check_hvac(hvac)
            except Exception as exc:
                hvac, why = None, f"heating controller error: {type(exc).__name__}: {exc}"
            if why:
                reasons.append(why)
                hvac = fallback_hvac(t, why)
            if tick:
                self._timing_s = {"preview": t1 - t0, "heating": tick() - t1}
        self._heating_diag = self._controller_internals()
        self._plan_t_s, self._preview, self._hvac = t, preview, hvac
        self._plan_reasons = reasons

    def step(self, inp: TickInput) -> TickOutput:
        input_reason = check_vehicle(inp, self.max_input_age_s)
        observe_reason = ""
        observe = getattr(self.preview_source, "observe", None)
        if observe is not None:
            try:
                observe(inp)
            except Exception as exc:  # a bad V2I frame must not stop the tick
                observe_reason = f"V2I observe error: {type(exc).__name__}: {exc}"
        due = self._due(inp.t_s)
        if due:
            self._plan(inp, input_reason)
        reasons = list(self._plan_reasons)
        if observe_reason:
            reasons.append(observe_reason)
        if input_reason and input_reason not in reasons:
            reasons.append(input_reason)
        assert self._preview is not None and self._hvac is not None
        valid = not reasons and self._preview.valid and self._hvac.valid
        diagnostics = {"replanned": due, "plan_t_s": self._plan_t_s, "reasons": reasons}
        if due and self._heating_diag:
            diagnostics["heating"] = self._heating_diag
        if due and self.timer is not None:
            diagnostics["timing_s"] = dict(self._timing_s)
        return TickOutput(t_s=inp.t_s, preview=self._preview, hvac=self._hvac, valid=valid,
                          diagnostics=diagnostics)
