"""The simulated Prius behind the CAN path: the stack sees the plant's sensors through the
codec (within scaling resolution and frame cycles), the car applies the command, and falls
back to its own HVAC setting when the stack stalls."""

from __future__ import annotations

import pytest

from ecoheat_core.heating.constant import BASELINE_TSP_C, BASELINE_W_BL_PCT
from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle.plant import Prius
from ecoheat_server.can import CanSimBridge, read_can_log

DT_S = 0.1


def test_plant_over_can_override_and_watchdog(tmp_path):
    car = Prius(ambient_c=-5.0)
    own = HvacCommand(t_s=0.0, tsp_c=BASELINE_TSP_C, w_bl_pct=BASELINE_W_BL_PCT)  # the car's own setting
    eco = None
    checked = 0
    with CanSimBridge(log=tmp_path / "plant.blf") as br:
        for k in range(400):  # 40 s; the stack stalls from 25 s on
            t = round(k * DT_S, 9)
            ov = br.car_override(t)
            car.step(DT_S, 0.6 if t < 15 else -0.3 if t < 22 else 0.0, ov.command if ov.active else own)
            truth = car.sensors()
            snap = br.exchange(truth)
            st = snap.state
            assert st.valid, snap.reason
            # fast frames are this tick's; thermal frames may be up to 0.4 s old (500 ms cycle)
            assert st.speed_mps == pytest.approx(truth.speed_mps, abs=0.003)
            assert st.engine_speed_rpm == pytest.approx(truth.engine_speed_rpm, abs=0.13)
            assert st.engine_on == truth.engine_on and st.soc == pytest.approx(truth.soc, abs=6e-5)
            assert st.position_m == pytest.approx(truth.position_m, abs=0.006)
            assert st.tsp_c == pytest.approx(truth.tsp_c, abs=0.006)
            if k % 5 == 0:  # the thermal frame was just sent
                assert st.coolant_c == pytest.approx(truth.coolant_c, abs=0.006)
                assert st.cabin_c == pytest.approx(truth.cabin_c, abs=0.006)
                checked += 1
            if k % 10 == 0:  # the "MPC" at 1 Hz decides on the decoded state
                eco = HvacCommand(t_s=t, tsp_c=19.0 if st.coolant_c < 70 else 21.0, w_bl_pct=55.0, mode="eco")
            if t < 25.0:
                br.send_command(eco, t)  # every tick, the latest command
            if k == 240:
                assert car.w_bl_pct == pytest.approx(55.0, abs=0.006)  # the override is in force
        assert checked == 80
        # stalled at 25 s: released after 0.5 s, back on the car's own setting
        assert not ov.active and ov.watchdog_tripped
        assert car.tsp_c == pytest.approx(BASELINE_TSP_C) and car.w_bl_pct == pytest.approx(BASELINE_W_BL_PCT)
        assert snap.extras["hvac_watchdog_tripped"] is True
        s = br.summary()
        assert s["watchdog_trips"] == 1
        assert sum(s["state_frames"]["dropped"].values()) == 0
    assert read_can_log(tmp_path / "plant.blf").complete
