"""Energy balances of the plant close over a whole trip (fuel, wheels, losses, battery, heat)."""

import pytest

from ecoheat_core.vehicle.params import load_vehicle_params

REL_TOL = 0.01


@pytest.mark.parametrize("ambient", [-11.0, 6.0])
def test_powertrain_energy_balance_closes(constant_runs, ambient):
    r = constant_runs[ambient]
    L = r.ledger
    sources = L["fuel_j"] + L["battery_chem_j"]
    sinks = (r.final["kinetic_j"] + L["aero_j"] + L["rolling_j"] + L["friction_brake_j"] + L["driveline_loss_j"]
             + L["mg_loss_j"] + L["battery_loss_j"] + L["aux_j"] + L["start_j"] + L["exhaust_j"] + L["coolant_in_j"])
    assert abs(sources - sinks) < REL_TOL * L["fuel_j"]
    # every loss is a loss
    for k in ("aero_j", "rolling_j", "friction_brake_j", "driveline_loss_j", "mg_loss_j", "battery_loss_j", "exhaust_j"):
        assert L[k] >= 0.0, k


def test_battery_energy_matches_soc(constant_runs):
    r = constant_runs[-8.0]
    p = load_vehicle_params()
    e_batt = p.powertrain.battery_capacity_wh * 3600.0
    drawn = (r.summary["soc_start"] - r.summary["soc_end"]) * e_batt
    assert r.ledger["battery_chem_j"] == pytest.approx(drawn, rel=1e-6, abs=1.0)


@pytest.mark.parametrize("ambient", [-8.0, 20.0])
def test_coolant_and_cabin_heat_balances_close(constant_runs, ambient):
    r = constant_runs[ambient]
    L = r.ledger
    p = load_vehicle_params()
    c_cool = p.thermal.coolant_heat_capacity_j_per_k
    d_cool = r.final["coolant_j"] - c_cool * p.initial.coolant_c
    out = L["heater_j"] + L["radiator_j"] + L["block_loss_j"]
    assert abs(L["coolant_in_j"] - d_cool - out) < REL_TOL * L["coolant_in_j"]
    th = p.thermal
    e0 = (th.cabin_air_heat_capacity_j_per_k + th.cabin_interior_heat_capacity_j_per_k) * p.initial.cabin_c
    d_cab = r.final["cabin_j"] - e0
    assert abs(L["cabin_vent_in_j"] + L["occupant_j"] - L["cabin_shell_loss_j"] - d_cab) < REL_TOL * L["cabin_vent_in_j"]


def test_soc_stays_in_window(constant_runs):
    p = load_vehicle_params().supervisor
    for r in constant_runs.values():
        soc = r.trace["soc"]
        assert soc.min() > p.soc_min - 0.05 and soc.max() < p.soc_max + 0.05


def test_edahe_matches_plant_vent_enthalpy(constant_runs):
    r = constant_runs[-8.0]
    assert r.summary["e_dahe_mj"] == pytest.approx(r.ledger["p_dahp_j"] * 1e-6, rel=1e-9)
