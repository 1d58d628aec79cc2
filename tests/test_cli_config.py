"""One run configuration (``loop.params``: ``RunParams``, the trip's key, and ``LiveSettings``, a
session's pacing and live bus): every range is declared there once, and the CLI's options, the
REST ``SessionRequest`` and the sweep grid's axes take theirs from it. The bounds are read back
from what typer and the OpenAPI schema built, so a range written a second time anywhere fails
here. And the tick logs written before the split (their params carry the live settings) still
read."""

from __future__ import annotations

import gzip
import json
import re
from pathlib import Path

import pytest

from ecoheat_core.loop.params import (CONFIG_MODELS, LEGACY_LIVE_KEYS, Bounds, LiveSettings,
                                      RunParams, SourceUnavailable, bounded_fields, bounds,
                                      bounds_of, params_from_header)
from ecoheat_core.sweep.grid import AXES, DEFAULTS, GRID_AXES, GridError, parse_grid
from ecoheat_server import cli
from ecoheat_server.app import create_app
from ecoheat_server.commands import common
from ecoheat_server.settings import Settings

REFS = Path(__file__).resolve().parent / "replay_refs"
# the commands whose options set the run configuration (sysid's --seed is its excitation's)
CONFIG_COMMANDS = ("simulate", "serve", "experiment")
MODEL_BOUNDS = {name: b for model in CONFIG_MODELS for name, b in bounded_fields(model).items()}


def _cli_options():
    """(command, option) of every option of every ``ecoheat`` command, as typer built them."""
    for name in cli.COMMANDS:
        mod = __import__(f"ecoheat_server.commands.{name}", fromlist=["command"])
        for p in common.command_params(mod.command):
            yield name, p


# bounded fields that no command sets: the EPA tests' HVAC settings (experiments.validate)
NOT_OPTIONS = {"constant_tsp_c", "constant_w_bl_pct"}


def test_the_models_declare_the_ranges_the_issue_names():
    assert set(MODEL_BOUNDS) == {"ambient_c", "seed", "soak_min", "penetration", "speedup",
                                 "eco_cruise_mps", *NOT_OPTIONS}
    # the planner's cruise preference: its own EadParams range (a cruise of 3..40 m/s)
    assert MODEL_BOUNDS["eco_cruise_mps"] == Bounds(3.0, 40.0, True, True, "m/s")
    assert MODEL_BOUNDS["ambient_c"] == Bounds(-40.0, 45.0, True, True, "C")  # the plant's range
    # the HVAC's accepted inputs (the Prius's setpoint LO .. HI, the blower's PWM)
    assert MODEL_BOUNDS["constant_tsp_c"] == Bounds(15.0, 32.0, True, True, "C")
    assert MODEL_BOUNDS["constant_w_bl_pct"] == Bounds(0.0, 100.0, True, True, "%")
    assert not set(RunParams.__pydantic_fields__) & set(LiveSettings.__pydantic_fields__)


def test_the_cli_bounds_are_the_models():
    seen = set()
    for cmd, p in _cli_options():
        assert p.min is None and p.max is None, f"{cmd} --{p.name}: a range of its own"
        meta = getattr(p.type_descriptor.validation_annotation, "__metadata__", ())
        got = bounds_of(meta)
        want = MODEL_BOUNDS.get(p.name)
        if want is None or (cmd not in CONFIG_COMMANDS and got is None):
            assert got is None, f"{cmd} {p.opts}: bounded, but no model field {p.name!r} is"
            continue
        assert got == want._replace(unit=""), f"{cmd} {p.opts}: {got} != the model's {want}"
        seen.add(p.name)
    assert seen == set(MODEL_BOUNDS) - NOT_OPTIONS  # every bounded field is an option somewhere


def test_the_api_bounds_are_the_models():
    schema = create_app(Settings()).openapi()["components"]["schemas"]["SessionRequest"]
    seen = set()
    for name, prop in schema["properties"].items():
        (num,) = [a for a in prop.get("anyOf", [prop]) if a.get("type") != "null"]
        lo = num.get("minimum", num.get("exclusiveMinimum"))
        hi = num.get("maximum", num.get("exclusiveMaximum"))
        got = None if lo is None and hi is None else Bounds(
            lo, hi, "exclusiveMinimum" not in num, "exclusiveMaximum" not in num)
        want = MODEL_BOUNDS.get(name)
        assert got == (want._replace(unit="") if want else None), name
        seen.add(name)
    assert {"ambient_c", "seed", "soak_min", "speedup"} <= seen


@pytest.mark.parametrize("axis", [a for a in AXES if a in MODEL_BOUNDS])
def test_the_grid_bounds_and_defaults_are_the_models(axis):
    b = MODEL_BOUNDS[axis]
    assert DEFAULTS[axis] == RunParams.__pydantic_fields__[axis].default
    above = b.hi + 1 if isinstance(b.hi, int) else b.hi * 2 + 1
    with pytest.raises(GridError, match=re.escape(f"outside {b.text()}")):
        parse_grid(f"[axes]\n{axis} = [{above}]\n")
    assert set(GRID_AXES) == set(AXES) - set(RunParams.__pydantic_fields__)


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--ambient-c", "46"], "--ambient-c"),
    (["simulate", "--ambient-c", "nan"], "--ambient-c"),
    (["serve", "--speedup", "0"], "--speedup"),
    (["serve", "--speedup", "0.001"], "--speedup"),
    (["serve", "--ambient-c", "45", "--seed", "-1"], "--seed"),
    (["experiment", "eco-driving", "--penetration", "0"], "--penetration"),
])
def test_an_option_out_of_its_range_is_a_one_line_error(argv, needle, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ecoheat: error: ") and err.count("\n") == 1 and needle in err


def test_the_run_params_refuse_a_value_out_of_range_and_a_live_setting():
    with pytest.raises(ValueError, match="ambient_c"):
        RunParams(ambient_c=50.0)
    with pytest.raises(ValueError, match="speedup"):
        RunParams(speedup=2.0)  # a session's pacing, not the trip's key: LiveSettings
    assert bounds(LiveSettings, "speedup").text() == "0.01..100 x"


def _ref_header() -> dict:
    with gzip.open(REFS / "default_eco.jsonl.gz", "rt") as fh:
        return json.loads(fh.readline())


def test_an_old_header_with_the_live_settings_still_reads():
    header = _ref_header()
    assert set(LEGACY_LIVE_KEYS) <= set(header["params"])  # written before the split
    params = params_from_header(header)
    assert params.mode == "replay" and params.heating == header["params"]["heating"]
    assert not any(hasattr(params, k) for k in LEGACY_LIVE_KEYS)


def test_an_unknown_header_key_is_refused_by_name():
    header = _ref_header()
    header["params"]["warp_drive"] = True
    with pytest.raises(SourceUnavailable, match="unknown field 'warp_drive'"):
        params_from_header(header)
    header["params"].pop("warp_drive")
    header["params"]["ambient_c"] = 99.0
    with pytest.raises(SourceUnavailable, match="params.ambient_c"):
        params_from_header(header)
