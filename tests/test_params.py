import pytest

from ecoheat_core.params import ParamError
from ecoheat_core.vehicle.params import DEFAULT_VEHICLE_FILE, load_vehicle_params


def test_default_file_loads():
    p = load_vehicle_params()
    assert p.body.mass_kg > 1000 and p.supervisor.heat_on_coolant_c == 63.0


def test_unknown_key_is_refused_with_its_name():
    with pytest.raises(ParamError, match="unknown key BodyParams.mass_lb"):
        load_vehicle_params(overrides={"body": {"mass_lb": 3300}})


def test_out_of_range_value_is_refused_with_its_name():
    with pytest.raises(ParamError, match="ThermalParams.coolant_heat_capacity_j_per_k.*below"):
        load_vehicle_params(overrides={"thermal": {"coolant_heat_capacity_j_per_k": -5.0}})


def test_inconsistent_hysteresis_is_refused():
    with pytest.raises(ParamError, match="heat_off_coolant_c"):
        load_vehicle_params(overrides={"supervisor": {"heat_off_coolant_c": 60.0}})


def test_missing_section_and_bad_toml(tmp_path):
    text = DEFAULT_VEHICLE_FILE.read_text()
    f = tmp_path / "v.toml"
    f.write_text(text.replace("[initial]", "[initial_conditions]"))
    with pytest.raises(ParamError, match="unknown section|missing section"):
        load_vehicle_params(f)
    f.write_text("[body\nmass_kg = 1")
    with pytest.raises(ParamError, match="not valid TOML"):
        load_vehicle_params(f)
