"""The shared loop: a trip through it against a second, bare implementation of the same physics
(driver model + plant + controller, no stack, no meter, no log), the tick log's fast encoder
against the plain one, and a gzip log cut off mid-write."""

import gzip
import json

import numpy as np
import pytest

from ecoheat_core import energy
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.loop.run import run_trip, simulate_profile
from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.ticklog import read_ticklog, to_jsonable
from ecoheat_core.profiles import ProfileTarget, city_profile, preview_from_profile
from ecoheat_core.vehicle.driver import DriverModel
from ecoheat_core.vehicle.plant import Prius

PROFILE = city_profile([(14.0, 20.0, 15.0), (16.0, 15.0, 30.0)])


def bare_trip(t, v, ambient_c):
    """The plant driven by hand: 10 Hz steps, the heating controller at 1 Hz on a 40 s preview,
    fuel integrated from the plant's own fuel rate."""
    car, drv, ctl, f = Prius(ambient_c=ambient_c), DriverModel(seed=0), ConstantHeating(), ProfileTarget(t, v)
    soc0, fuel_g, cmd = car.soc, 0.0, None
    n = int(round(t[-1] / 0.1))
    for k in range(n):
        if k % 10 == 0:
            cmd = ctl.command(car.sensors(), preview_from_profile(t, v, k * 0.1, 40.0, target=f))
        row = car.step(0.1, drv.accel_cmd(k * 0.1, car.v_mps, f), cmd)
        fuel_g += row["fuel_rate_gps"] * 0.1
    eta = energy.eta_batt(None, ambient_c)
    return energy.e_eq_j(fuel_g * 1e-3 * energy.LHV_J_PER_KG, soc0, car.soc, eta=eta) * 1e-6, \
        car.position_m


def test_loop_trip_equals_a_bare_plant_loop():
    e_bare, x_bare = bare_trip(PROFILE.t_s, PROFILE.v_mps, -8.0)
    s = simulate_profile(PROFILE.t_s, PROFILE.v_mps, ambient_c=-8.0, heating="constant").summary
    assert s["e_eq_mj"] == pytest.approx(e_bare, rel=1e-9)
    assert s["distance_m"] == pytest.approx(x_bare, abs=1e-9)


def test_fast_encoder_equals_plain_encoding_and_a_cut_gzip_log_keeps_its_ticks(tmp_path):
    log = tmp_path / "t.jsonl.gz"
    trip = run_trip(RunParams(scenario="default", heating="eco", ambient_c=-8.0), log_path=log,
                    end_s=20.0, collect=True)
    raw = [json.loads(x) for x in gzip.open(log, "rt")]
    ticks = [r for r in raw if r["kind"] == "tick"]
    assert raw[-1]["kind"] == "end" and len(ticks) == trip.loop.ticks == 201
    for rec, out in zip(ticks, trip.loop.outputs):
        assert rec["output"] == json.loads(json.dumps(to_jsonable(out)))
    # a run killed mid-write: the gzip stream ends inside a block
    data = log.read_bytes()
    cut = tmp_path / "cut.jsonl.gz"
    cut.write_bytes(data[: len(data) // 2])
    part = read_ticklog(cut)
    assert part.error is not None and "truncated" in part.error
    assert 0 < len(part.ticks) < 201
    assert [r.k for r in part.ticks] == list(range(len(part.ticks)))


def test_a_trip_is_reproducible_from_its_key():
    p = RunParams(scenario="default", heating="eco-predictive", ambient_c=-4.0, seed=3)
    a = run_trip(p, end_s=60.0).summary
    b = run_trip(p, end_s=60.0).summary
    assert a == b
    c = run_trip(RunParams(scenario="default", heating="eco-predictive", ambient_c=-4.0, seed=4),
                 end_s=60.0).summary
    assert c["e_eq_mj"] != a["e_eq_mj"]  # the driver's wander is seeded


def test_the_tablets_running_totals_end_at_the_trip_summary():
    trip = run_trip(RunParams(scenario="default", ambient_c=0.0), end_s=30.0)
    # the running figures a tablet sees at the last tick are the summary's totals
    fig = trip.loop.trip.figures()
    assert fig["e_eq_j"] * 1e-6 == trip.summary["e_eq_mj"]
    assert np.isfinite(trip.summary["e_dahe_mj"]) and trip.summary["invalid_samples"] == 0


def test_a_profile_sampled_in_one_pass_gives_each_sample_as_a_lookup_would():
    """``ProfileTarget.sample`` (one search per run of times) against numpy's interpolation and
    against one lookup per time, on knots that are uneven, repeated and outrun at both ends."""
    rng = np.random.default_rng(3)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 3.0, 60))])
    t[20] = t[21]  # a repeated knot (a jump)
    v = rng.uniform(0.0, 20.0, t.size)
    f = ProfileTarget(t, v)
    for t0, dt, n in ((-5.0, 1.0, 41), (3.3, 0.7, 200), (t[-1] - 10.0, 1.0, 41), (t[19] - 0.5, 0.25, 9)):
        got = np.array(f.sample(t0, dt, n))
        xs = t0 + dt * np.arange(n)
        assert got.tolist() == [f(x) for x in xs.tolist()]  # the same values, bit for bit
        keep = np.abs(xs - t[20]) > 1e-9  # np.interp may pick either side of a jump
        assert got[keep] == pytest.approx(np.interp(xs[keep], t, v), abs=1e-9)
    assert ProfileTarget([2.0], [5.0]).sample(0.0, 1.0, 4) == (5.0, 5.0, 5.0, 5.0)
