"""The tablet's HVAC panel gets the comfort index in every frame, computed at a low rate off the
MPC's path (``frame.build_frame`` -> ``heating.comfort.ComfortMeter``)."""

import json
import time

from ecoheat_core.heating.comfort import ComfortMeter
from ecoheat_core.stack import fallback_hvac, fallback_preview
from ecoheat_core.types import TickInput, TickOutput
from ecoheat_server.frame import Frame, build_frame
from tests.factories import parked_state


def frame(seq, t, cabin):
    v = parked_state(t, coolant_c=70.0, cabin_c=cabin, t_ain_c=35.0, ambient_c=-8.0)
    out = TickOutput(t_s=t, preview=fallback_preview(t, 0.0, "test"), hvac=fallback_hvac(t, "test"))
    extra = {"fuel_j": 0.0, "e_eq_j": 0.0, "distance_m": 0.0, "bad_samples": 0}
    return build_frame(seq=seq, mode="sim", inp=TickInput(t_s=t, vehicle=v), out=out, extra=extra,
                       tick_unix_s=0.0)


def test_frame_carries_the_comfort_index():
    ComfortMeter.load_backend_async()
    ComfortMeter._backend_ready.wait(60.0)
    f = frame(1, 0.0, 21.0)
    json.dumps(f, allow_nan=False)
    c = f["comfort"]
    assert set(c) == {"pmv", "ppd", "mrt_c", "air_speed_mps", "status"}
    assert c["status"] == "ok" and -1.5 < c["pmv"] < 0.5 and c["mrt_c"] == 21.0
    Frame.model_validate(f)  # the frame's published models (build_frame built it from them)
    # low rate: held between evaluations, recomputed after eval_period_s of run time
    assert frame(2, 1.0, 25.0)["comfort"]["pmv"] == c["pmv"]
    later = frame(60, 6.0, 25.0)["comfort"]
    assert later["pmv"] > c["pmv"]
    # a new run (seq restarts) starts a new MRT estimate
    assert frame(1, 0.0, 15.0)["comfort"]["mrt_c"] == 15.0


def test_frame_comfort_is_cheap():
    frame(1, 0.0, 20.0)
    t0 = time.perf_counter()
    for k in range(200):
        frame(k + 2, 0.1 * (k + 1), 20.0)
    assert (time.perf_counter() - t0) / 200 < 2e-3
