"""The websocket frame of ``/ws/advisory``, defined once: the typed models below are the
format, ``build_frame`` fills them each tick, and the JSON Schema served at
``/api/schema/frame.json`` (and kept in ``docs/frame.schema.json``) is generated from them
(``frame_json_schema``). SI units; non-finite numbers are ``null``. Semantics, versioning and
rates: docs/wire-format.md."""

from __future__ import annotations

import json
import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from ecoheat_core.heating.comfort import ComfortMeter
from ecoheat_core.preview import FRAME_PREVIEW_MAX_S
from ecoheat_core.types import TickInput, TickOutput
from ecoheat_server.advice import InstructionFilter, plan_instruction

SIGNALS_SHOWN = 3  # next intersections in a frame

Num = float | None


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PreviewPoint(_M):
    t_s: Num = Field(description="run time, s")
    v_mps: Num = Field(description="planned speed, m/s")


class GreenWindow(_M):
    start_s: Num = Field(description="run time the window opens, s")
    end_s: Num = Field(description="run time it closes, s")


class SignalAhead(_M):
    id: str = Field(description="intersection id")
    distance_m: Num = Field(description="stop line distance ahead, m")
    state: Literal["green", "yellow", "red"] = Field(description="phase of the ego movement")
    time_to_change_s: Num = Field(description="seconds until the phase changes")
    strategy: str | None = Field(description="the planner's strategy for this intersection")
    green_window: GreenWindow | None = Field(
        description="when the planner can pass (after the queue ahead; not the signal's green)")


class Instruction(_M):
    kind: Literal["stop", "wait", "speed_up", "slow_down", "hold", "none"] = Field(
        description="the one instruction shown to the driver (advice.py; 2 s hold, a stop too)")
    target_mps: Num = Field(description="speed to reach (speed_up / slow_down) or keep (hold), m/s")
    distance_m: Num = Field(description="stop: distance to where the plan stands still, m")


class Hvac(_M):
    tsp_c: Num = Field(description="cabin setpoint in force, C")
    w_bl_pct: Num = Field(description="blower PWM in force, %")
    mode: str = Field(description="the heating strategy (heating.registry), fallback included")
    valid: bool = Field(description="false: the command is the baseline fallback")
    reason: str = Field(description="why, when not valid")


class Comfort(_M):
    pmv: Num = Field(description="ISO 7730 predicted mean vote (-3 cold .. +3 hot)")
    ppd: Num = Field(description="ISO 7730 predicted percentage dissatisfied, %")
    mrt_c: Num = Field(description="mean radiant temperature used (controller's estimate), C")
    air_speed_mps: Num = Field(description="air speed at the occupants from the blower flow, m/s")
    status: str = Field(description="ok, loading, no data, or why the index is unavailable")


class Trip(_M):
    fuel_j: Num = Field(description="fuel energy so far, J")
    e_eq_j: Num = Field(description="SOC-corrected equivalent energy so far, J")
    distance_m: Num = Field(description="distance since the run started, m")
    bad_samples: Num = Field(description="ticks whose signals were unusable for the trip figures")


class Frame(_M):
    """One advisory frame, server -> tablet."""

    type: Literal["advisory"] = Field(description="frame kind")
    seq: int = Field(description="frame counter of this run, from 1")
    mode: Literal["sim", "replay", "live"] = Field(description="source of the inputs")
    t_s: Num = Field(description="run time of the tick, s")
    tick_unix_s: float = Field(description="wall clock when the tick started (latency only)")
    speed_mps: Num = Field(description="current vehicle speed, m/s")
    advised_mps: Num = Field(description="advised speed now, m/s")
    position_m: Num = Field(description="distance along the route, m")
    preview: list[PreviewPoint] = Field(description="planned speed, 1 s apart, <= 60 s ahead")
    preview_valid: bool = Field(description="false: the advice is a fallback; do not follow it")
    strategy: Literal["cruise", "speed_up", "slow_down", "stop", "none"] = Field(
        description="the planner's strategy for the next intersection")
    instruction: Instruction = Field(description="the driver's instruction from the plan's next 10 s")
    signals: list[SignalAhead] = Field(description="next intersections ahead (<= 3)")
    hvac: Hvac
    coolant_c: Num = Field(description="coolant temperature, C")
    cabin_c: Num = Field(description="cabin air temperature, C")
    ambient_c: Num = Field(description="ambient temperature, C")
    soc: Num = Field(description="battery state of charge, 0..1")
    engine_on: bool = Field(description="engine running")
    comfort: Comfort
    trip: Trip
    valid: bool = Field(description="the whole output is trustworthy")
    reasons: list[str] = Field(description="why not, when valid is false")


def frame_json_schema() -> dict:
    """The JSON Schema of ``Frame`` (draft 2020-12), as served at ``/api/schema/frame.json``."""
    schema = Frame.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "/api/schema/frame.json"
    return schema


# ---------------------------------------------------------------- building a frame
def _num(x: float | None, nd: int = 3) -> float | None:
    """JSON-safe number: NaN/inf -> null (JSON.parse refuses NaN)."""
    if x is None or not isinstance(x, (int, float)) or not math.isfinite(x):
        return None
    return round(float(x), nd)


_COMFORT: dict = {}  # build_frame's comfort meter (one per process; reset with each new run)


def _comfort_field(seq: int, inp: TickInput) -> dict:
    """The HVAC panel's comfort index (``heating.comfort.ComfortMeter``): ISO 7730 PMV/PPD from
    the cabin air, the controller-side MRT estimate and the blower flow, recomputed every
    ``eval_period_s`` of data time; pythermalcomfort is loaded off the tick thread (until then,
    and on any fault, the numbers are null with a ``status``)."""
    try:
        meter = _COMFORT.get("meter")
        if meter is None:
            meter = _COMFORT["meter"] = ComfortMeter()
        if seq == 1:
            meter.reset()
        v = inp.vehicle
        c = meter.update(inp.t_s, v.cabin_c, v.w_bl_pct)
        return {"pmv": _num(c.get("pmv"), 2), "ppd": _num(c.get("ppd"), 1),
                "mrt_c": _num(c.get("mrt_c"), 2), "air_speed_mps": _num(c.get("air_speed_mps"), 2),
                "status": str(c.get("status", ""))}
    except Exception as exc:  # a display figure must never cost the frame
        return {"pmv": None, "ppd": None, "mrt_c": None, "air_speed_mps": None,
                "status": f"error: {type(exc).__name__}"}


_TRIP_FIELDS = tuple(Trip.model_fields)


def build_frame(*, seq: int, mode: str, inp: TickInput, out: TickOutput, extra: dict,
                tick_unix_s: float, instruction_filter: InstructionFilter | None = None) -> dict:
    """The websocket frame of one tick: a validated ``Frame`` (a value the models refuse raises,
    and the caller counts a frame error), serialized to the dict the broadcaster sends as JSON.

    ``instruction`` is ``advice.plan_instruction`` of this frame's preview, passed through
    ``instruction_filter`` (the run's 2 s hold) when one is given, raw otherwise. ``trip`` holds
    the trip meter's figures of ``extra`` (``loop.summary.TripMeter.figures``; null if absent)."""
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
    try:
        # from the frame's own (rounded) numbers, so that a client can recompute it exactly
        t_f, v_f = _num(t), _num(v.speed_mps)
        instr = plan_instruction(t_f, v_f if v_f is not None else math.nan,
                                 [(q["t_s"], q["v_mps"]) for q in preview], bool(p.valid))
        if instruction_filter is not None:
            instr = instruction_filter.update(t_f, instr)
        instruction = instr.as_dict()
    except Exception:  # a display figure must never cost the frame
        instruction = {"kind": "none", "target_mps": None, "distance_m": None}
    h = out.hvac
    reasons = list(out.diagnostics.get("reasons", ())) if isinstance(out.diagnostics, dict) else []
    frame = Frame(
        type="advisory", seq=seq, mode=mode, t_s=_num(t), tick_unix_s=round(tick_unix_s, 6),
        speed_mps=_num(v.speed_mps), advised_mps=_num(p.speed_at(t)),
        position_m=_num(v.position_m, 1),
        preview=preview, preview_valid=bool(p.valid), strategy=p.strategy,
        instruction=instruction,
        signals=signals,
        hvac={"tsp_c": _num(h.tsp_c, 2), "w_bl_pct": _num(h.w_bl_pct, 1), "mode": h.mode,
              "valid": bool(h.valid), "reason": h.reason},
        coolant_c=_num(v.coolant_c, 2), cabin_c=_num(v.cabin_c, 2),
        ambient_c=_num(v.ambient_c, 2), soc=_num(v.soc, 4), engine_on=bool(v.engine_on),
        comfort=_comfort_field(seq, inp),
        trip={key: _num(extra.get(key), 1) for key in _TRIP_FIELDS},
        valid=bool(out.valid), reasons=reasons,
    )
    return frame.model_dump()


if __name__ == "__main__":  # docs/frame.schema.json: python -m ecoheat_server.frame > docs/frame.schema.json
    print(json.dumps(frame_json_schema(), indent=2, ensure_ascii=False))
