"""The docs quote the data files they describe: when a file is re-made (``ecoheat sysid
--calibrate`` rewrites the beta table), the page that describes it must be changed with it.
(The beta table was once re-calibrated on another trip while docs/eco-heating.md went on
describing the former one.)"""

from __future__ import annotations

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _paragraph(text: str, start: str) -> str:
    i = text.index(start)
    j = text.find("\n\n", i)
    return re.sub(r"\s+", " ", text[i:j if j > 0 else None])


def test_eco_heating_page_describes_the_beta_table_in_the_repo():
    table = json.loads((ROOT / "ecoheat_core" / "params" / "beta_table.json").read_text())
    cal = table["calibration"]
    doc = _paragraph((ROOT / "docs" / "eco-heating.md").read_text(), "Table in the repo")
    assert f"stop value {cal['beta_stop']:g}" in doc
    assert f"`beta_high` {round(cal['beta_high'], 3):g}" in doc
    # the trip it was calibrated on, e.g. "corridor eco-trajectory (seed 0)"
    m = re.match(r"(.+?) \(seed (\d+)\)", cal["profile"])
    assert m, cal["profile"]
    assert f"{m.group(1)} of seed {m.group(2)}" in doc
    assert f"parity gap {cal['parity_gap_pct']:+.2f} %" in doc


def test_yardstick_page_quotes_the_identified_battery_rates():
    """docs/yardstick.md's table of eta_batt is the one in params/battery_rate.json (re-made by
    scripts/identify_battery_rate.py): every variant's rate at every ambient, to 3 decimals."""
    data = json.loads((ROOT / "ecoheat_core" / "params" / "battery_rate.json").read_text())
    doc = (ROOT / "docs" / "yardstick.md").read_text()
    for name, v in data["variants"].items():
        label = "default" if name == "default" else f"`{name}`"
        row = next(line for line in doc.splitlines() if line.startswith(f"| {label} "))
        cells = [c.strip() for c in row.strip("|").split("|")]
        pts = sorted(v["points"], key=lambda p: p["ambient_c"])
        assert cells[1:1 + len(pts)] == [f"{p['eta_batt']:.3f}" for p in pts], (name, cells)
