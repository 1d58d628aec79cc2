"""The plant's road load against the EPA road-load curve of the label group's tested car, by a
coastdown (the plant let roll in neutral, its force read from its deceleration, as a coastdown
test reads it), and the physics of the curve's use: drag follows the air's density on the road
and not on a dynamometer; a coastdown's kinetic energy goes into the road load alone. And the
new plant keys' declared ranges."""

import pytest

from ecoheat_core.params import ParamError
from ecoheat_core.vehicle import coastdown as C
from ecoheat_core.vehicle.params import DEFAULT_VEHICLE_FILE, load_vehicle_params, load_vehicle_variant
from ecoheat_core.vehicle.plant import Prius

# The curve as recorded in docs/calibration.md ("Road load"), in the test car list's own units:
# A 23.08 lbf, B 0 lbf/mph, C 0.01831 lbf/mph^2. Converted here by hand, not by the plant:
# 1 lbf = 4.4482216 N, 1 mph = 0.44704 m/s.
EPA_A_N = 23.08 * 4.4482216
EPA_B_N_PER_MPS = 0.0
EPA_C_N_PER_MPS2 = 0.01831 * 4.4482216 / 0.44704 ** 2


def _epa_force_n(mph):
    v = mph * 0.44704
    return EPA_A_N + EPA_B_N_PER_MPS * v + EPA_C_N_PER_MPS2 * v * v


@pytest.mark.parametrize("ambient_c", [24.0, -6.7])
def test_dynamometer_coastdown_from_70_mph_matches_the_epa_curve(ambient_c):
    """The paper's car on the dynamometer (the EPA tests' plant), let roll from 70 mph: the force
    fitted to its deceleration is the EPA curve within 3 % at 20, 40 and 60 mph, at the warm and
    the cold test's temperatures (a dynamometer's set curve does not follow the cell's air)."""
    dyno = load_vehicle_variant("prius2017_dyno")
    t, v = C.simulate(dyno, ambient_c=ambient_c)
    assert v[0] == pytest.approx(70 * 0.44704) and v[-1] < 10 * 0.44704
    fit = C.fitted_curve(t, v, dyno.body.mass_kg * dyno.body.rotating_mass_factor)
    for mph in (20.0, 40.0, 60.0):
        s = mph * 0.44704
        got = fit[0] + fit[1] * s + fit[2] * s * s
        assert got == pytest.approx(_epa_force_n(mph), rel=0.03), mph


def test_road_coastdown_is_the_curve_at_its_reference_air_and_denser_air_drags_more():
    """On the road the aerodynamic term is proportional to the air's density (ideal gas, here by
    hand): at the curve's reference density (SAE J2263's 20 C, 98.21 kPa) the plant rolls down the
    EPA curve; at -10 C and sea-level pressure its C is larger by the density ratio, its A the
    same."""
    rho = lambda t_c, p_pa: p_pa / (287.05 * (t_c + 273.15))  # noqa: E731
    ref = load_vehicle_params(overrides={"body": {"air_pressure_pa": 98210.0}})
    t, v = C.simulate(ref, ambient_c=20.0)
    m_eff = ref.body.mass_kg * ref.body.rotating_mass_factor
    a0, _, c0 = C.fitted_curve(t, v, m_eff)
    assert a0 == pytest.approx(EPA_A_N, rel=0.02) and c0 == pytest.approx(EPA_C_N_PER_MPS2, rel=0.02)
    cold = load_vehicle_params()
    t, v = C.simulate(cold, ambient_c=-10.0)
    a1, _, c1 = C.fitted_curve(t, v, m_eff)
    assert c1 / c0 == pytest.approx(rho(-10.0, 101325.0) / rho(20.0, 98210.0), rel=0.01)
    assert a1 == pytest.approx(a0, rel=0.01)


def test_a_coastdown_turns_kinetic_energy_into_road_load_alone():
    """Rolling in neutral: no friction braking, no net traction (within the 10 Hz steps' speed
    lag); the kinetic energy lost is the road load's work (energy conservation, independent of
    the curve's form)."""
    car = Prius(ambient_c=10.0, params=load_vehicle_params())
    car.v_mps = 30.0
    ke0 = car.kinetic_energy_j()
    while car.v_mps > 5.0:
        car.step(0.1, car.coast_accel_mps2(), None, row=False)
    led = car.ledger
    assert led.aero_j + led.rolling_j == pytest.approx(ke0 - car.kinetic_energy_j(), rel=2e-3)
    assert led.friction_brake_j == pytest.approx(0.0, abs=1e-6)
    assert abs(led.wheel_traction_j) < 2e-3 * (led.aero_j + led.rolling_j)


def test_lbf_curve_conversion_is_the_textbook_one():
    a, b, c = C.curve_lbf_to_si(1.0, 1.0, 1.0)
    assert a == pytest.approx(4.4482216, rel=1e-7)
    assert b == pytest.approx(4.4482216 / 0.44704, rel=1e-7)
    assert c == pytest.approx(4.4482216 / 0.44704 ** 2, rel=1e-7)


# ---------------------------------------------------------------- the new keys' ranges
NEW_KEYS = {
    ("body", "road_load_a_n"): -1.0,
    ("body", "road_load_b_n_per_mps"): 500.0,
    ("body", "road_load_c_n_per_mps2"): 0.0,
    ("body", "road_load_reference_air_density_kgpm3"): 2.5,
    ("body", "aero_density_scaling"): 1.5,
    ("powertrain", "mg_efficiency_load_fraction"): [0.0, 0.5, 1.5],
    ("powertrain", "mg_efficiency_map"): [0.83, 0.9, 1.2],
}


@pytest.mark.parametrize("section,key", sorted(NEW_KEYS))
def test_new_key_out_of_range_is_refused_naming_it(section, key):
    with pytest.raises(ParamError, match=rf"\.{key}: value .* (above|below) the allowed"):
        load_vehicle_params(overrides={section: {key: NEW_KEYS[(section, key)]}})


@pytest.mark.parametrize("section,key", sorted(NEW_KEYS))
def test_new_key_missing_is_refused_naming_it(tmp_path, section, key):
    lines = [ln for ln in DEFAULT_VEHICLE_FILE.read_text().splitlines() if not ln.startswith(f"{key} =")]
    f = tmp_path / "v.toml"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ParamError, match=rf"missing key \w+Params\.{key}"):
        load_vehicle_params(f)


def test_old_guessed_body_parameters_are_refused():
    """Rolling resistance, drag coefficient and frontal area are replaced by the EPA curve: a file
    that still gives them is refused, not silently ignored."""
    for key, val in (("rolling_resistance", 0.0075), ("drag_coefficient", 0.24), ("frontal_area_m2", 2.2)):
        with pytest.raises(ParamError, match=f"unknown key BodyParams.{key}"):
            load_vehicle_params(overrides={"body": {key: val}})


def test_mg_map_must_be_increasing_in_load_and_paired():
    with pytest.raises(ParamError, match="mg_efficiency_load_fraction must be strictly increasing"):
        load_vehicle_params(overrides={"powertrain": {"mg_efficiency_load_fraction": [0.0, 0.5, 0.5],
                                                      "mg_efficiency_map": [0.8, 0.9, 0.9]}})
    with pytest.raises(ParamError, match="equal length"):
        load_vehicle_params(overrides={"powertrain": {"mg_efficiency_map": [0.8, 0.9]}})
