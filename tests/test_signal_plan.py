"""SignalPlan arithmetic against an independent answer: the plan's timeline laid out interval by
interval (green, yellow, red, green, ...) from a green start, scanned in small steps.

* dyadic plans (quarter seconds) scanned every 1/128 s (~0.008 s): every time is exact in
  binary, so the answer must be exact, at the boundaries too (a state starts at its boundary);
* decimal plans (centiseconds) scanned every 0.01 s: exact away from boundaries; at a boundary
  the float arithmetic may land on either side, and nothing worse;
* arbitrary floats (hypothesis) against the timeline walked in exact rational arithmetic.
Negative times and times far from the offset are included.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecoheat_core.types import SignalPlan

DYADIC = 128  # ticks per second of the exact scans
DECIMAL = 100  # ticks per second of the 0.01 s scans


def _timeline(cycle: int, green: int, yellow: int, offset: int, k_lo: int, k_hi: int):
    """Intervals (state, start, end, cycle index) in integer ticks covering [k_lo, k_hi], laid
    end to end from a green start at or before k_lo. Cycle n is its red then its green (which
    starts at offset + n * cycle) and yellow. Zero-length intervals are left out."""
    red = cycle - green - yellow
    n = (k_lo - offset) // cycle - 1  # a green start before k_lo (a starting point, no more)
    t = offset + n * cycle
    out = []
    while t <= k_hi + cycle:
        for state, dur, label in (("green", green, n), ("yellow", yellow, n),
                                  ("red", red, n + 1)):
            if dur > 0:
                out.append((state, t, t + dur, label))
            t += dur
        n += 1
    return out


def _scan(intervals, ks):
    """For each tick of the sorted ``ks``: the interval containing it and the one ending at it
    (None if ``k`` is not a boundary)."""
    i = 0
    for k in map(int, ks):
        while intervals[i][2] <= k:
            i += 1
        prev = intervals[i - 1] if intervals[i][1] == k else None
        yield k, intervals[i], prev


def _check_plan(plan: SignalPlan, ints: tuple, ticks: int, ks, *, exact: bool):
    cycle, green, yellow, offset = ints
    intervals = _timeline(cycle, green, yellow, offset, int(ks[0]), int(ks[-1]))
    tol = 0.0 if exact else 1e-9 * max(1.0, abs(ks[0]) / ticks, abs(ks[-1]) / ticks)
    boundaries = 0
    for k, (state, start, end, n), prev in _scan(intervals, ks):
        t = k / ticks
        got_state, got_ttc = plan.state_at(t)
        got_el = plan.elapsed_in_state(t)
        got_n = plan.cycle_index(t)
        want = (state, (end - k) / ticks, (k - start) / ticks)
        if prev is not None:
            boundaries += 1
        ok = (got_state == want[0] and abs(got_ttc - want[1]) <= tol
              and abs(got_el - want[2]) <= tol)
        if not ok and not exact and prev is not None:
            # At a boundary rounding may still give the state that ends here.
            want = (prev[0], 0.0, (prev[2] - prev[1]) / ticks)
            ok = (got_state == want[0] and abs(got_ttc - want[1]) <= tol
                  and abs(got_el - want[2]) <= tol)
        assert ok, (plan, t, (got_state, got_ttc, got_el), want)
        # cycle_index: the cycle whose red started at or before t (rounding only at a red start)
        if exact or not (prev is not None and state == "red"):
            assert got_n == n, (plan, t, got_n, n)
        else:
            assert got_n in (n, n - 1), (plan, t, got_n, n)
    # cycle_times(n): where the timeline's red of cycle n starts and its green starts and ends
    red_start = {n: start for state, start, _, n in intervals if state == "red"}
    for state, start, end, n in intervals:
        if state == "green" and n in red_start:
            want = (red_start[n] / ticks, start / ticks, end / ticks)
            got = plan.cycle_times(n)
            assert all(abs(g - w) <= tol for g, w in zip(got, want)), (plan, n, got, want)
    return boundaries


def _random_plan(rng, ticks: int, unit: int):
    """(SignalPlan, its durations in ticks): durations and offset multiples of ``unit`` ticks."""
    def q(lo_s, hi_s):
        return int(rng.integers(round(lo_s * ticks / unit), round(hi_s * ticks / unit) + 1)) * unit
    cycle = q(30, 150)
    yellow = int(rng.choice([0, q(2, 6)]))  # sometimes no yellow at all
    green = q(5, cycle / ticks - yellow / ticks - 0.5)
    green = min(green, cycle - yellow - unit)  # red at least one unit
    offset = q(-400, 400)
    plan = SignalPlan(cycle_s=cycle / ticks, green_s=green / ticks, yellow_s=yellow / ticks,
                      offset_s=offset / ticks)
    return plan, (cycle, green, yellow, offset)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_dyadic_plans_exact_including_boundaries_and_negative_times(seed):
    rng = np.random.default_rng(1000 + seed)
    for _ in range(3):
        plan, ints = _random_plan(rng, DYADIC, DYADIC // 4)  # quarter seconds
        cycle = ints[0]
        # about two cycles around a random time, negative ones included
        center = int(rng.integers(-600, 600)) * DYADIC
        ks = np.arange(center - cycle, center + cycle + 1)
        assert _check_plan(plan, ints, DYADIC, ks, exact=True) >= 4
    # far from the offset (three days), still exact
    plan, ints = _random_plan(rng, DYADIC, DYADIC // 4)
    ks = np.arange(3 * 86400 * DYADIC, 3 * 86400 * DYADIC + ints[0] + 1)
    _check_plan(plan, ints, DYADIC, ks, exact=True)


@pytest.mark.parametrize("seed", range(4))
def test_decimal_plans_at_centisecond_steps(seed):
    rng = np.random.default_rng(2000 + seed)
    for _ in range(3):
        plan, ints = _random_plan(rng, DECIMAL, 1)  # centiseconds
        center = int(rng.integers(-600, 600)) * DECIMAL
        ks = np.arange(center - ints[0], center + ints[0] + 1)
        assert _check_plan(plan, ints, DECIMAL, ks, exact=False) >= 4


def test_boundary_convention_by_hand():
    # green [10, 40), yellow [40, 43), red [43, 110) = [-17, 10) of the next cycle, cycle 100 s
    plan = SignalPlan(cycle_s=100.0, green_s=30.0, yellow_s=3.0, offset_s=10.0)
    assert plan.red_s == 67.0
    assert plan.state_at(10.0) == ("green", 30.0) and plan.elapsed_in_state(10.0) == 0.0
    assert plan.state_at(40.0) == ("yellow", 3.0) and plan.elapsed_in_state(40.0) == 0.0
    assert plan.state_at(43.0) == ("red", 67.0) and plan.elapsed_in_state(43.0) == 0.0
    assert plan.state_at(-57.0) == ("red", 67.0)  # 43 - 100
    assert plan.state_at(9.5) == ("red", 0.5) and plan.elapsed_in_state(9.5) == 66.5
    assert plan.cycle_times(0) == (-57.0, 10.0, 40.0)
    assert plan.cycle_times(-1) == (-157.0, -90.0, -60.0)
    assert plan.cycle_index(-57.0) == 0 and plan.cycle_index(-57.5) == -1
    assert plan.cycle_index(42.99) == 0 and plan.cycle_index(43.0) == 1


def _exact_answer(cycle: Fraction, green: Fraction, yellow: Fraction, offset: Fraction,
                  t: Fraction):
    """Walk the timeline from the green start at the offset, one interval at a time."""
    red = cycle - green - yellow
    g = offset
    n = 0
    while g > t:  # walk back to a green start at or before t
        g -= cycle
        n -= 1
    while g + cycle <= t:
        g += cycle
        n += 1
    # t is in [g, g + cycle): green n, yellow n, red of cycle n + 1
    for state, start, dur, label in (("green", g, green, n), ("yellow", g + green, yellow, n),
                                     ("red", g + green + yellow, red, n + 1)):
        if start <= t < start + dur:
            return state, start + dur - t, t - start, label, (start, start + dur)
    raise AssertionError("not covered")


@settings(max_examples=400, deadline=None)
@given(cycle=st.floats(30.0, 200.0), green_frac=st.floats(0.05, 0.9),
       yellow=st.floats(0.0, 6.0), offset=st.floats(-1000.0, 1000.0),
       t=st.floats(-20000.0, 20000.0))
@pytest.mark.slow
def test_arbitrary_floats_against_exact_timeline(cycle, green_frac, yellow, offset, t):
    green = green_frac * (cycle - yellow)
    plan = SignalPlan(cycle_s=cycle, green_s=green, yellow_s=yellow, offset_s=offset)
    F = Fraction
    state, ttc, el, n, (a, b) = _exact_answer(F(cycle), F(green), F(yellow), F(offset), F(t))
    tol = 1e-9 * max(abs(t), abs(offset), cycle)
    if min(F(t) - a, b - F(t)) <= F(tol):
        return  # within rounding of a boundary: covered by the grid tests
    assert plan.state_at(t) == (state, pytest.approx(float(ttc), abs=tol))
    assert plan.elapsed_in_state(t) == pytest.approx(float(el), abs=tol)
    assert plan.cycle_index(t) == n
    t_r, t_g, t_ge = plan.cycle_times(n)
    assert t_r <= t + tol and t < plan.cycle_times(n + 1)[0] + tol
    assert t_ge - t_g == pytest.approx(green, abs=tol)
