"""The person at the wheel in the corridor is the driver model (loop/corridor.py), one pipeline
for both arms: the plant leads and SUMO's ego is its shadow; the arms differ in the brain (the
planner's advice, or the human model's intention). Both cover the route, stay with SUMO's ego,
and track like a person."""

import numpy as np
import pytest

from ecoheat_core.sweep.trips import corridor_params, run_keyed
from ecoheat_core.loop import corridor as cs

pytestmark = pytest.mark.slow  # SUMO runs

ROUTE_M = 3540.0  # traffic/plymouth.toml


@pytest.fixture(scope="module")
def trips():
    return {d: run_keyed(corridor_params(d, 0, ambient_c=20.0), record_trace=True)
            for d in ("eco", "normal")}


def test_both_trips_cover_the_route(trips):
    for d, tr in trips.items():
        assert tr.source.arrived, d
        assert abs(tr.summary["distance_m"] / ROUTE_M - 1.0) < 0.01, (d, tr.summary["distance_m"])


@pytest.mark.parametrize("driving", ["eco", "normal"])
def test_sumo_ego_is_the_shadow_of_the_plant(trips, driving):
    src = trips[driving].source
    d = np.asarray(src.drift_m)
    assert len(d) > 500
    # the shadow is commanded to where the plant goes; the plant never gets more than the
    # guard's margin ahead of it (a car ahead, a red: SUMO holds the shadow, the guard brakes)
    assert np.percentile(np.abs(d), 50) < 1.0 and d.max() < cs.GUARD_MARGIN_M + 1.0, \
        (np.percentile(np.abs(d), 50), d.max())
    st = src.stats()
    assert st["coupling"] == "plant leads, SUMO shadow"
    assert st["brain"] == ("planner" if driving == "eco" else "idm_city")
    # the speed error against the brain's intended speed is the person's, not zero
    assert 0.3 < st["tracking_mean_abs_mph"] < 2.5, st


def test_the_human_brain_is_the_models_choice(trips):
    """The human's intention never exceeds the limit times the speed factor SUMO drew for
    that driver (0.8-1.2 at SUMO's default normc(1, 0.1, 0.2, 2)), and stops at reds: it is 0
    at some point after the start, and reaches the car's cruise near the limit. Its preview is
    the model's chosen acceleration held for 2 s (a model decides an acceleration)."""
    src = trips["normal"].source
    v = np.array([pv.v_mps[0] for _, pv in src.brain_record])
    for _, pv in src.brain_record:
        assert pv.dt_s == cs.EXTRAPOLATE_MAX_S and len(pv.v_mps) == 2
    f = src.stats()["brain_speed_factor"]
    assert 0.8 <= f <= 1.2
    assert v.max() <= 17.88 * f + 1e-9 and v.max() > 0.8 * 17.88 * f
    assert (v[len(v) // 10:] < 0.1).any()


def test_the_baseline_human_is_inside_the_rde_bounds_on_a_few_seeds(trips):
    """The EU RDE dynamics bounds (Reg. (EU) 2017/1151 Annex IIIa App. 7a, computed here from
    the plant's 1 Hz speed by experiments.rde) on the normal trips of seeds 0-2: neither too
    dynamic nor too timid (issue 26); SUMO's default Wiedemann, through the same pipeline, is
    too dynamic on seed 0 (why it is not the baseline)."""
    from ecoheat_core.experiments import rde
    from ecoheat_core.experiments.trips import trace_1hz

    def ind(tr):
        return rde.indicators(trace_1hz(tr.trace)[1], v_limit_mps=17.88)

    runs = [trips["normal"]] + [run_keyed(corridor_params("normal", s, ambient_c=20.0),
                                          record_trace=True) for s in (1, 2)]
    for tr in runs:
        x = ind(tr)
        assert x["inside"], x
    import dataclasses

    w = run_keyed(dataclasses.replace(corridor_params("normal", 0, ambient_c=20.0),
                                      human_model="wiedemann"), record_trace=True)
    assert ind(w)["too_dynamic"]
