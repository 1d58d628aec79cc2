"""One registry per vocabulary: heating modes (``heating.registry.STRATEGIES``), driving modes and
scenarios (``loop.scenarios``), built-in trips (``profiles.BUILTIN_PROFILES``). The CLI's choices,
the API's enums, ``types.HeatingMode``, the DBC's value table and the docs' lists all agree with
them; a heating mode the DBC does not know is refused loudly."""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path
from typing import get_args, get_type_hints

import pytest

from ecoheat_core.heating import registry
from ecoheat_core.heating.registry import ALL_HEATING_MODES, HEATING_MODES, STRATEGIES, HeatingStrategy
from ecoheat_core.loop.scenarios import DRIVING_MODES, NAMED_SCENARIOS, SCENARIOS
from ecoheat_core.profiles import BUILTIN_PROFILES
from ecoheat_core.types import HeatingMode, HvacCommand
from ecoheat_server.commands import common

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
CODES = {s.name: s.can_code for s in STRATEGIES.values()}


# ---------------------------------------------------------------- heating registry and types
def test_heating_mode_type_is_the_registry():
    # a str marked as the registry's names (not a Literal: types cannot import the registry,
    # whose controllers import types); the tick-log reader enforces them (below)
    assert get_args(HeatingMode) == (str, "ecoheat_core.heating.registry.STRATEGIES")
    assert get_type_hints(HvacCommand, include_extras=True)["mode"] == HeatingMode
    assert ALL_HEATING_MODES == tuple(STRATEGIES)
    assert HEATING_MODES == tuple(n for n, s in STRATEGIES.items() if s.selectable)
    assert "fallback" in ALL_HEATING_MODES and "fallback" not in HEATING_MODES
    assert len(set(CODES.values())) == len(CODES)


def test_make_heating_builds_every_selectable_mode_and_refuses_the_rest():
    for name in HEATING_MODES:
        assert callable(registry.make_heating(name).command)
    for name in ("fallback", "bogus"):
        with pytest.raises(ValueError, match="unknown heating mode"):
            registry.make_heating(name)


def test_ticklog_decodes_registry_names_strictly():
    from ecoheat_core.loop.ticklog import TickLogError, from_jsonable, to_jsonable

    cmd = HvacCommand(t_s=1.0, tsp_c=22.0, w_bl_pct=40.0)
    for name in ALL_HEATING_MODES:
        c = dataclasses.replace(cmd, mode=name)
        assert from_jsonable(HvacCommand, to_jsonable(c)) == c
    for bad in ("bogus", 3, None, ["eco"]):
        with pytest.raises(TickLogError, match="HvacCommand.mode"):
            from_jsonable(HvacCommand, {**to_jsonable(cmd), "mode": bad})


def test_ticklog_follows_a_registry_change(monkeypatch):
    from ecoheat_core.loop.ticklog import from_jsonable, to_jsonable

    _with_mode(monkeypatch, "eco-new", _free_code())
    c = HvacCommand(t_s=1.0, tsp_c=22.0, w_bl_pct=40.0, mode="eco-new")
    assert from_jsonable(HvacCommand, to_jsonable(c)) == c


def test_experiment_modes_are_the_registry():
    from ecoheat_core.experiments import eco_heating

    assert eco_heating.MODES == HEATING_MODES


# ---------------------------------------------------------------- DBC value table
def _dbc_text() -> str:
    from ecoheat_server.can.dbc import default_dbc_path

    return default_dbc_path().read_text()


def test_dbc_value_table_is_the_registry():
    from ecoheat_server.can.dbc import load_dbc

    m = re.search(r'^VAL_ 960 HeatingMode (.*);', _dbc_text(), re.M)
    assert m, "no VAL_ line for HeatingMode"
    pairs = re.findall(r'(\d+) "([^"]*)"', m.group(1))
    assert {name: int(code) for code, name in pairs} == CODES
    sig = load_dbc().get_message_by_name("EH_HvacCommand").get_signal_by_name("HeatingMode")
    assert {str(v): int(k) for k, v in sig.choices.items()} == CODES
    assert sig.maximum >= max(CODES.values()) + 1  # room to grow
    # every other signal of the command frame where it was
    layout = {s.name: (s.start, s.length) for s in load_dbc().get_message_by_name("EH_HvacCommand").signals}
    assert layout == {"SetpointCmd": (0, 16), "BlowerPwmCmd": (16, 16), "OverrideRequest": (32, 1),
                      "HeatingMode": (33, 3), "CommandValid": (36, 1), "Counter": (52, 4),
                      "Checksum": (56, 8)}


def test_every_heating_mode_round_trips_over_can():
    from ecoheat_server.can.codec import decode_hvac_command, encode_hvac_command

    for name, code in CODES.items():
        msg = encode_hvac_command(HvacCommand(t_s=0.5, tsp_c=21.0, w_bl_pct=30.0, mode=name), 3)
        assert (msg.data[4] >> 1) & 0x7 == code  # bits 33..35
        assert decode_hvac_command(msg).command.mode == name


def _free_code() -> int:
    """A code the HeatingMode signal holds (0..7) that no mode uses yet."""
    return next(c for c in range(8) if c not in CODES.values())


def _dbc_with(tmp_path: Path, pairs: str) -> Path:
    """The packaged DBC with ``pairs`` (e.g. ``4 "x"``) appended to HeatingMode's VAL_ table."""
    text, n = re.subn(r'^(VAL_ 960 HeatingMode .*?)\s*;', rf'\1 {pairs} ;', _dbc_text(), flags=re.M)
    assert n == 1
    path = tmp_path / "changed.dbc"
    path.write_text(text)
    return path


def _with_mode(monkeypatch, name: str, code: int) -> None:
    monkeypatch.setitem(STRATEGIES, name, HeatingStrategy(
        name=name, can_code=code, description="test mode", factory=lambda beta=None: None))


def test_a_mode_the_dbc_does_not_list_is_refused(monkeypatch):
    from ecoheat_server.can.dbc import DbcMismatchError, load_dbc

    code = _free_code()
    _with_mode(monkeypatch, "eco-new", code)
    with pytest.raises(DbcMismatchError, match=rf"VAL_ table of EH_HvacCommand.HeatingMode .*{code}: DBC None, "
                                               r"registry 'eco-new'"):
        load_dbc()


def test_a_code_that_does_not_fit_the_signal_is_refused(monkeypatch, tmp_path):
    from ecoheat_server.can.dbc import DbcMismatchError, load_dbc

    _with_mode(monkeypatch, "eco-wide", 8)
    with pytest.raises(DbcMismatchError, match=r"code 8 \('eco-wide'\) does not fit"):
        load_dbc(_dbc_with(tmp_path, '8 "eco-wide"'))


def test_a_dbc_entry_the_registry_lacks_is_refused(tmp_path):
    from ecoheat_server.can.dbc import DbcMismatchError, load_dbc

    code = _free_code()
    with pytest.raises(DbcMismatchError, match=f"{code}: DBC 'ghost', registry None"):
        load_dbc(_dbc_with(tmp_path, f'{code} "ghost"'))


def test_a_new_mode_with_its_dbc_entry_is_encoded_and_decoded(monkeypatch, tmp_path):
    """Adding a strategy: its registry entry and its VAL_ pair; the codec needs no change."""
    from ecoheat_server.can.codec import CanEncodeError, HvacCommandDecoder, encode_hvac_command
    from ecoheat_server.can.dbc import load_dbc

    code = _free_code()
    _with_mode(monkeypatch, "eco-new", code)
    db = load_dbc(_dbc_with(tmp_path, f'{code} "eco-new"'))
    dec = HvacCommandDecoder(db)
    msg = encode_hvac_command(HvacCommand(t_s=0.0, tsp_c=20.0, w_bl_pct=50.0, mode="eco-new"), 0, db=db)
    assert (msg.data[4] >> 1) & 0x7 == code
    assert dec.feed(msg) == "ok" and dec.latest.command.mode == "eco-new"
    with pytest.raises(CanEncodeError, match="unknown heating mode"):
        encode_hvac_command(HvacCommand(t_s=0.0, tsp_c=20.0, w_bl_pct=50.0, mode="bogus"), 0, db=db)


def test_a_received_code_without_a_name_is_dropped_as_range():
    from ecoheat_server.can.codec import HvacCommandDecoder, encode_hvac_command
    from ecoheat_server.can.dbc import frame_checksum

    msg = encode_hvac_command(HvacCommand(t_s=0.0, tsp_c=20.0, w_bl_pct=50.0), 0)
    msg.data[4] = (msg.data[4] & ~0x0E) | (_free_code() << 1)
    msg.data[7] = frame_checksum(msg.arbitration_id, msg.data)
    dec = HvacCommandDecoder()
    assert dec.feed(msg) == "range" and dec.latest is None


# ---------------------------------------------------------------- CLI choices and API enums
def _choices(command) -> dict[str, tuple]:
    """The choices of a command's options, as typer builds them."""
    return {p.name: typing.get_args(p.type_descriptor.annotation)
            for p in common.command_params(command)
            if typing.get_origin(p.type_descriptor.annotation) is typing.Literal}


def test_serve_choices_are_the_registries():
    from ecoheat_server.commands import serve

    ch = _choices(serve.command)
    assert ch["heating"] == HEATING_MODES
    assert ch["driving"] == tuple(DRIVING_MODES)
    assert ch["scenario"] == NAMED_SCENARIOS
    assert set(NAMED_SCENARIOS) <= set(SCENARIOS) and "profile" not in NAMED_SCENARIOS


def test_simulate_and_experiment_choices_are_the_registries():
    from ecoheat_server.commands import experiment, simulate

    ch = _choices(simulate.command)
    assert ch["heating"] == HEATING_MODES
    assert ch["driving"] == tuple(DRIVING_MODES)
    for mod in (simulate, experiment):
        (p,) = [p for p in common.command_params(mod.command) if p.name == "profile"]
        assert p.metavar == "FILE.csv|" + "|".join(BUILTIN_PROFILES)


def test_api_enums_are_the_registries():
    from ecoheat_server.app import create_app
    from ecoheat_server.settings import Settings

    props = create_app(Settings()).openapi()["components"]["schemas"]["SessionRequest"]["properties"]

    def enum(field):
        return tuple(next(a["enum"] for a in props[field]["anyOf"] if "enum" in a))

    assert enum("heating") == HEATING_MODES
    assert enum("driving") == tuple(DRIVING_MODES)
    assert enum("scenario") == NAMED_SCENARIOS


# ---------------------------------------------------------------- docs
# A list in the docs is a table right after a line ``<!-- registry:KEY -->``; the first cell of
# each row (after the header and separator) holds the name in backticks.
_MARK = re.compile(r"<!--\s*registry:([\w-]+)\s*-->")


def marked_tables(path: Path) -> dict[str, list[list[str]]]:
    """KEY -> the rows (cells stripped, name unquoted in the first) of each marked table."""
    lines = path.read_text().splitlines()
    out: dict[str, list[list[str]]] = {}
    for i, line in enumerate(lines):
        m = _MARK.fullmatch(line.strip())
        if not m:
            continue
        assert m.group(1) not in out, f"{path.name}: two tables marked {m.group(1)}"
        rows = []
        for row in lines[i + 1:]:
            if not row.lstrip().startswith("|"):
                break
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", row.strip().strip("|"))])
        assert len(rows) > 2, f"{path.name}: marker {m.group(1)} is not followed by a table"
        for r in rows[2:]:
            name = re.fullmatch(r"`([^`]+)`", r[0])
            assert name, f"{path.name} ({m.group(1)}): first cell {r[0]!r} is not a `name`"
            r[0] = name.group(1)
        out[m.group(1)] = rows[2:]
    return out


def _names(rows) -> list[str]:
    return sorted(r[0] for r in rows)


DOC_LISTS = {
    "server.md": {"scenarios": NAMED_SCENARIOS, "driving-modes": tuple(DRIVING_MODES),
                  "heating-selectable": HEATING_MODES, "builtin-profiles": tuple(BUILTIN_PROFILES)},
    "can.md": {"heating-can-codes": ALL_HEATING_MODES},
    "wire-format.md": {"heating-modes": ALL_HEATING_MODES, "scenarios": NAMED_SCENARIOS,
                       "driving-modes": tuple(DRIVING_MODES)},
}


@pytest.mark.parametrize("doc", sorted(DOC_LISTS))
def test_docs_lists_are_the_registries(doc):
    tables = marked_tables(DOCS / doc)
    for key, names in DOC_LISTS[doc].items():
        assert key in tables, f"docs/{doc}: no table marked <!-- registry:{key} -->"
        assert _names(tables[key]) == sorted(names), f"docs/{doc} ({key}) differs from the registry"


def test_docs_can_codes_and_selectability_are_the_registry():
    codes = {r[0]: int(r[1]) for r in marked_tables(DOCS / "can.md")["heating-can-codes"]}
    assert codes == CODES
    sel = {r[0]: r[1].split(":")[0] for r in marked_tables(DOCS / "wire-format.md")["heating-modes"]}
    assert sel == {n: "yes" if s.selectable else "no" for n, s in STRATEGIES.items()}


def test_server_docs_cli_synopsis_lists_the_choices():
    text = (DOCS / "server.md").read_text()
    for flag, names in (("--heating", HEATING_MODES), ("--driving", tuple(DRIVING_MODES)),
                        ("--scenario", NAMED_SCENARIOS)):
        m = re.search(rf"\[{flag} ([\w|-]+)\]", text)
        assert m, f"docs/server.md: no [{flag} a|b] in the CLI synopsis"
        assert sorted(m.group(1).split("|")) == sorted(names), f"docs/server.md: {flag} choices"
