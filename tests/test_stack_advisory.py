"""AdvisoryStack: 1 Hz planning on data time, held plan between, flagged fallbacks on bad input."""

from __future__ import annotations

import math

import pytest

from ecoheat_core.heating.constant import BASELINE_TSP_C, BASELINE_W_BL_PCT, ConstantHeating
from ecoheat_core.stack import AdvisoryStack, PlannerPreview
from ecoheat_core.types import HvacCommand, SpeedPreview, TickInput, V2IFrame, VehicleState
from tests.factories import vehicle_state


def state(t: float, **kw) -> VehicleState:
    return vehicle_state(t, **{"maf_gps": 4.0, "coolant_c": 85.0, "t_ain_c": 45.0,
                               "position_m": 10.0 * t, **kw})


class RampPlanner:
    """Planner-shaped test object: speed ramps up 0.5 m/s per s from the current speed."""

    def __init__(self):
        self.calls = []

    def plan(self, t_s, position_m, speed_mps, v2i):
        self.calls.append((t_s, position_m, speed_mps, v2i))
        return SpeedPreview(t0_s=t_s, dt_s=1.0, v_mps=tuple(speed_mps + 0.5 * i for i in range(41)),
                            strategy="speed_up")


def make(planner=None, heating=None):
    planner = planner or RampPlanner()
    return AdvisoryStack(preview_source=PlannerPreview(planner),
                         heating=heating or ConstantHeating()), planner


def test_replans_at_1hz_on_data_time_and_holds_between():
    stack, planner = make()
    outs = [stack.step(TickInput(t_s=k * 0.1, vehicle=state(k * 0.1))) for k in range(35)]
    replanned = [k for k, o in enumerate(outs) if o.diagnostics["replanned"]]
    assert replanned == [0, 10, 20, 30]  # k * 0.1 float noise must not shift the schedule
    assert len(planner.calls) == 4
    assert all(o.valid for o in outs)
    assert outs[15].preview is outs[10].preview  # held plan
    assert outs[15].preview.t0_s == pytest.approx(1.0)


def test_planner_receives_vehicle_position_speed_and_v2i():
    stack, planner = make()
    v2i = V2IFrame(t_s=0.0)
    stack.step(TickInput(t_s=0.0, vehicle=state(0.0, position_m=123.0, speed_mps=7.0), v2i=v2i))
    assert planner.calls[0] == (0.0, 123.0, 7.0, v2i)


def test_heating_controller_sees_state_and_preview():
    seen = []

    class Heating:
        def command(self, st, preview=None):
            seen.append((st, preview))
            return HvacCommand(t_s=st.t_s, tsp_c=20.0, w_bl_pct=30.0, mode="eco")

    stack, _ = make(heating=Heating())
    out = stack.step(TickInput(t_s=0.0, vehicle=state(0.0)))
    assert out.hvac.mode == "eco" and out.hvac.tsp_c == 20.0
    assert seen[0][1] is out.preview


@pytest.mark.parametrize("bad", [dict(speed_mps=math.nan), dict(valid=False),
                                 dict(coolant_c=math.inf), dict(t_s=-5.0)])
def test_bad_vehicle_input_gives_flagged_fallback_without_calling_planner(bad):
    stack, planner = make()
    out = stack.step(TickInput(t_s=0.0, vehicle=state(0.0, **bad)))
    assert not out.valid and not out.preview.valid and not out.hvac.valid
    assert out.hvac.mode == "fallback"
    assert (out.hvac.tsp_c, out.hvac.w_bl_pct) == (BASELINE_TSP_C, BASELINE_W_BL_PCT)
    assert out.diagnostics["reasons"]
    assert planner.calls == []
    assert all(math.isfinite(v) and v >= 0 for v in out.preview.v_mps)


def test_input_going_stale_between_plans_invalidates_the_held_output():
    stack, _ = make()
    assert stack.step(TickInput(t_s=0.0, vehicle=state(0.0))).valid
    out = stack.step(TickInput(t_s=0.9, vehicle=state(0.0)))  # same old state 0.9 s later
    assert not out.valid and "stale" in out.diagnostics["reasons"][0]


def test_planner_exception_and_nan_plan_degrade_to_fallback():
    class Broken:
        def plan(self, *a):
            raise RuntimeError("solver blew up")

    class NanPlan:
        def plan(self, t_s, *a):
            return SpeedPreview(t0_s=t_s, dt_s=1.0, v_mps=(1.0, math.nan))

    class Plan:
        def __init__(self, v):
            self.v = v

        def plan(self, t_s, *a):
            return SpeedPreview(t0_s=t_s, dt_s=1.0, v_mps=self.v)

    for planner, word in ((Broken(), "solver blew up"), (NanPlan(), "non-finite"),
                          (Plan((3.0, -0.1, 2.0)), "negative"), (Plan((3.0, "4", 2.0)), "non-finite")):
        stack, _ = make(planner=planner)
        out = stack.step(TickInput(t_s=0.0, vehicle=state(0.0, speed_mps=6.0)))
        assert not out.valid and not out.preview.valid
        assert word in out.preview.reason
        assert out.preview.v_mps[0] == 6.0  # conservative: hold the current speed
        assert out.hvac.valid  # heating still ran on a (flagged) held-speed preview


def test_heating_exception_gives_baseline_fallback():
    class Broken:
        def command(self, st, preview=None):
            raise ValueError("bad model")

    stack, _ = make(heating=Broken())
    out = stack.step(TickInput(t_s=0.0, vehicle=state(0.0)))
    assert out.preview.valid and not out.hvac.valid and not out.valid
    assert out.hvac.mode == "fallback" and "bad model" in out.hvac.reason


def test_time_going_backwards_restarts_the_schedule():
    stack, planner = make()
    stack.step(TickInput(t_s=50.0, vehicle=state(50.0)))
    out = stack.step(TickInput(t_s=0.0, vehicle=state(0.0)))
    assert out.diagnostics["replanned"] and out.preview.t0_s == 0.0


def test_injected_timer_reports_solve_times_only_on_replans():
    ticks = iter(range(1000))
    stack = AdvisoryStack(preview_source=PlannerPreview(RampPlanner()), heating=ConstantHeating(),
                          timer=lambda: float(next(ticks)))
    a = stack.step(TickInput(t_s=0.0, vehicle=state(0.0)))
    b = stack.step(TickInput(t_s=0.1, vehicle=state(0.1)))
    assert a.diagnostics["timing_s"] == {"preview": 1.0, "heating": 1.0}
    assert "timing_s" not in b.diagnostics


def test_planner_observe_is_fed_every_tick_and_its_faults_are_flagged():
    class Observing(RampPlanner):
        def __init__(self):
            super().__init__()
            self.seen = []

        def observe(self, v2i):
            if v2i.t_s < 0:
                raise ValueError("bad frame")
            self.seen.append(v2i.t_s)

    planner = Observing()
    stack, _ = make(planner=planner)
    for k in range(5):
        t = k * 0.1
        out = stack.step(TickInput(t_s=t, vehicle=state(t), v2i=V2IFrame(t_s=t)))
    assert planner.seen == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4]) and len(planner.calls) == 1
    assert out.valid
    out = stack.step(TickInput(t_s=0.5, vehicle=state(0.5), v2i=V2IFrame(t_s=-1.0)))
    assert not out.valid and "bad frame" in out.diagnostics["reasons"][0]
