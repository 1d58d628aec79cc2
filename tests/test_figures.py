"""The experiments' figures (``figures``) on small synthetic results, no SUMO: each is
a 300 dpi PNG plus an SVG, no legend covers an axes, the signal phases are drawn with a legend,
error bars only where there is a spread, labels grammatical."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.container import ErrorbarContainer
from PIL import Image

from ecoheat_core import figures
from ecoheat_core.experiments import combined, eco_driving
from ecoheat_core.sweep.trips import LOOP_TRIPS

SIGNALS = [{"id": "I1", "position_m": 300.0, "cycle_s": 60.0, "green_s": 30.0, "yellow_s": 3.0,
            "offset_s": 10.0},
           {"id": "I2", "position_m": 700.0, "cycle_s": 80.0, "green_s": 40.0, "yellow_s": 4.0,
            "offset_s": 25.0}]


def _drive(t, v_cruise, stop_at=None, stop_s=0.0):
    v = np.full(t.size, float(v_cruise))
    if stop_at is not None:
        v[(t >= stop_at) & (t < stop_at + stop_s)] = 0.0
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return {"t_s": t.tolist(), "v_mps": v.tolist(), "x_m": x.tolist()}


def _eco_driving_result(seeds=(0, 1, 2)):
    t = np.arange(0.0, 101.0)
    fd = {"seed": 0, "signals": SIGNALS, "length_m": 1000.0,
          "normal": _drive(t, 10.0, stop_at=30.0, stop_s=20.0), "eco": _drive(t, 9.0),
          "optimal": {k: v for k, v in _drive(t, 9.5).items() if k != "x_m"}}
    rows = []
    for s in seeds:
        rows += [{"driving": "normal", "seed": s, "e_eq_mj": 4.0 + 0.3 * s},
                 {"driving": "eco", "seed": s, "e_eq_mj": 3.5 + 0.2 * s},
                 {"driving": "optimal", "seed": s, "e_eq_mj": 3.0}]  # no spread: no error bar
    return {"runs": rows, "figure_data": fd, "pairs": len(seeds)}


def _overlap(a, b) -> bool:
    """Two display boxes share more than a pixel's width each way."""
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return w > 1.0 and h > 1.0


@pytest.fixture
def captured(monkeypatch):
    """Every figure passed to ``figures.save``, checked while it is still open: the legends off
    the axes and inside the figure; returns {stem: facts} (``errorbars``: error bars drawn)."""
    real = figures.save
    seen = {}

    def save(fig, out_dir, stem):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        legends = list(fig.legends) + [a.get_legend() for a in fig.axes if a.get_legend()]
        fb = fig.bbox
        for lg in legends:
            lb = lg.get_window_extent(r)
            assert fb.x0 - 1 <= lb.x0 and lb.x1 <= fb.x1 + 1 and fb.y0 - 1 <= lb.y0 \
                and lb.y1 <= fb.y1 + 1, f"{stem}: a legend is cut off by the figure's edge"
            for ax in fig.axes:
                assert not _overlap(lb, ax.get_window_extent(r)), \
                    f"{stem}: a legend overlaps an axes' data area"
                assert not _overlap(lb, ax.title.get_window_extent(r)), \
                    f"{stem}: a legend overlaps an axes' title"
            for t in (fig._suptitle, fig._supxlabel):
                if t is not None:
                    assert not _overlap(lb, t.get_window_extent(r)), f"{stem}: legend on a title"
        texts = [t.get_text() for t in fig.findobj(lambda o: hasattr(o, "get_text"))]
        seen[stem] = {
            "legend_labels": [t.get_text() for lg in legends for t in lg.get_texts()],
            "texts": texts,
            "errorbars": sum(len(c.lines[2][0].get_segments()) for a in fig.axes
                             for c in a.containers if isinstance(c, ErrorbarContainer)),
            "figsize": tuple(fig.get_size_inches()),
        }
        return real(fig, out_dir, stem)

    monkeypatch.setattr(figures, "save", save)
    return seen


def _check_files(paths, captured):
    pngs = [p for p in paths if p.suffix == ".png"]
    svgs = [p for p in paths if p.suffix == ".svg"]
    assert pngs and {p.stem for p in pngs} == {p.stem for p in svgs} == set(captured)
    for p in pngs:
        with Image.open(p) as im:
            dpi = im.info["dpi"]
            size = im.size
        assert dpi == pytest.approx((300, 300), abs=0.5)
        w, h = captured[p.stem]["figsize"]
        assert size == (round(w * 300), round(h * 300))
    for p in svgs:
        assert p.read_text().lstrip().startswith("<?xml") and "<svg" in p.read_text()[:2000]


@pytest.mark.slow
def test_eco_driving_figures(tmp_path, captured):
    paths = eco_driving.write_figures(_eco_driving_result(), tmp_path)
    _check_files(paths, captured)
    assert set(captured) == {"eco_driving_speed_profile", "eco_driving_speed_distance",
                             "eco_driving_savings"}
    for stem in ("eco_driving_speed_profile", "eco_driving_speed_distance"):
        labels = captured[stem]["legend_labels"]
        assert {f"signal phase: {c}" for c in ("green", "yellow", "red")} <= set(labels)
        assert any("eco" in lab for lab in labels) and any("DP optimum" in lab for lab in labels)
    # energy: normal and eco spread over seeds, the DP a constant 3.0 MJ: 2 bars; savings: eco
    # has a spread, the DP's saving varies too (normal varies): 2 bars
    assert captured["eco_driving_savings"]["errorbars"] == 4
    assert any("3 trip pairs" in t for t in captured["eco_driving_savings"]["texts"])


@pytest.mark.slow
def test_one_pair_has_no_error_bars_and_a_singular_label(tmp_path, captured):
    eco_driving.write_figures(_eco_driving_result(seeds=(0,)), tmp_path)
    facts = captured["eco_driving_savings"]
    assert facts["errorbars"] == 0
    texts = " ".join(facts["texts"])
    assert "1 trip pair" in texts and "1 trip pairs" not in texts


def test_signal_phases_cover_the_cycle():
    iv = figures.phase_intervals(SIGNALS[0], 0.0, 200.0)
    assert iv[0][0] == 0.0 and iv[-1][1] == 200.0
    assert all(a1 == pytest.approx(b0) for (_, a1, _), (b0, _, _) in zip(iv, iv[1:]))
    green = [(a, b) for a, b, s in iv if s == "green"]
    assert green[0] == (10.0, 40.0)  # offset 10 s, 30 s of green
    assert sum(b - a for a, b, s in iv if s == "red") == pytest.approx(
        sum(min(b, 200) - max(a, 0) for a, b in
            [(-17 + 60 * n, 10 + 60 * n) for n in range(5)] if min(b, 200) > max(a, 0)))


def test_error_bars_only_where_there_is_a_spread():
    assert not figures.has_spread(1, 2.0, 3.0)
    assert not figures.has_spread(5, 2.0, 2.0)
    assert figures.has_spread(2, 1.0, 3.0)
    st = figures.mean_ci([5.0])
    assert st["n"] == 1 and st["ci95"] == (5.0, 5.0)
    st = figures.mean_ci([1.0, 2.0, 3.0, float("nan"), None])
    assert st["n"] == 3 and st["ci95"][0] < 2.0 < st["ci95"][1]
    # exact: a resample's mean is 1 with probability 1/27 = 3.7 % (> 2.5 %), 3 likewise
    assert st["mean"] == 2.0 and st["ci95"] == pytest.approx((1.0, 3.0))
    assert figures.plural(1, "trip pair") == "1 trip pair"
    assert figures.plural(2, "trip pair") == "2 trip pairs"


def _heating_trace(amb, mode):
    t = np.arange(0.0, 300.0, 1.0)
    k = {"constant": 0.0, "eco": 1.0, "eco-predictive": 2.0}[mode]
    flat = 0 * t
    return {"t_s": t.tolist(), "v_mps": (10 + flat).tolist(), "v_target_mps": (10 + flat).tolist(),
            "tsp_c": (23 - k + flat).tolist(), "w_bl_pct": (40 - 5 * k + flat).tolist(),
            "coolant_c": (amb + t / 5).tolist(),
            "cabin_c": (amb + 25 * (1 - np.exp(-t / 80))).tolist(),
            "engine_speed_rpm": (1200 * (t % 60 < 30)).tolist(), "soc": (0.6 - 1e-4 * t).tolist()}


@pytest.mark.slow
def test_eco_heating_figures(tmp_path, captured):
    traces = {a: {m: _heating_trace(a, m) for m in ("constant", "eco", "eco-predictive")}
              for a in (-8.0, -11.0, 6.0)}

    def pair(group, s, ok=True):
        return {"group": group, "saving_pct": s, "e_dahe_change_pct": -s / 2, "parity_ok": ok,
                "predictive_saving_pct": s + 1, "predictive_e_dahe_change_pct": -s / 3,
                "predictive_parity_ok": ok}

    result = {"pairs": [pair("le_m5", 3.0), pair("le_m5", 5.0), pair("m5_0", 2.0),
                        pair("gt_0", 1.0, ok=False)]}
    paths = figures.eco_heating_traces(traces, tmp_path, label="synthetic", floor_c=18.0)
    paths += figures.eco_heating_savings(result, tmp_path)
    _check_files(paths, captured)
    assert set(captured) == {"eco_heating_inputs_m8", "eco_heating_engine_coolant_m8",
                             "eco_heating_soc_engine_m11", "eco_heating_p6",
                             "eco_heating_savings_by_group"}
    labels = set(captured["eco_heating_inputs_m8"]["legend_labels"])
    assert {"constant 23 C / 40 %", "eco (paper MPC)", "eco-predictive"} <= labels
    texts = " ".join(captured["eco_heating_inputs_m8"]["texts"])
    for name in ("T_sp", "W_bl", "coolant", "cabin"):
        assert name in texts
    # only <= -5 C has two pairs at parity: one error bar per mode and metric
    sv = captured["eco_heating_savings_by_group"]
    assert sv["errorbars"] == 4
    assert "none at parity" in sv["texts"]  # > 0 C: no pair at parity


@pytest.mark.slow
def test_combined_and_sweep_figures(tmp_path, captured):
    rows = [{"seed": s, "ambient_c": -8.0, "saving_pct": 20 + s, "predictive_saving_pct": 21 + s,
             "eco_driving_saving_pct": 15.0, "eco_heating_saving_pct": 5 + s,
             "predictive_eco_heating_saving_pct": math.nan} for s in range(3)]
    paths = combined.write_figures({"runs": rows, "target_pct": 19.0}, tmp_path)
    summary = {"baseline": {"driving": "normal"}, "groups": [
        {"penetration": p, "heating": "constant", "pairs": n, "saving_pct_mean": 10 * p,
         "saving_pct_ci95": [10 * p - w, 10 * p + w]}
        for p, n, w in ((0.1, 3, 1.0), (0.5, 1, 0.0), (1.0, 3, 2.0))]}
    paths += LOOP_TRIPS.write_figures(summary, tmp_path)
    _check_files(paths, captured)
    assert set(captured) == {"combined_savings", "saving_vs_penetration"}
    # combined: eco-driving alone has no spread, the predictive eco-heating has no data
    assert captured["combined_savings"]["errorbars"] == 3
    assert any("3 runs" in t for t in captured["combined_savings"]["texts"])
    assert captured["saving_vs_penetration"]["errorbars"] == 2  # the 1-seed point has none
