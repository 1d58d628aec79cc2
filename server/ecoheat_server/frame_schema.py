"""The websocket frame (``runtime.build_frame``) as typed models: the JSON Schema served at
``/api/schema/frame.json`` and the check of real frames in the tests. SI units; non-finite
numbers are ``null`` (docs/wire-format.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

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
    schema = Frame.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "/api/schema/frame.json"
    return schema
