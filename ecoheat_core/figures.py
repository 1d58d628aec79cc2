"""The experiments' figures, in the style of the paper's, and the one figure style they share.

The style (every figure of the project goes through it):
- ``new_figure``: constrained layout, so that a figure legend ``loc="outside ..."`` gets its own
  strip beside the axes and never covers data (``legend_outside``);
- ``save``: each figure as a 300 dpi PNG (``DPI``) and an SVG (``FORMATS``) of the same stem;
- ``errorbars`` / ``bars_with_ci``: means with 95 % confidence intervals, an error bar only where
  there is a spread (no bar for a single sample or a zero-width interval);
- ``draw_signal_phases``: the red / yellow / green phases of the signals at their stop lines, on a
  time-space diagram of either orientation, with ``phase_handles`` for their legend.

The figure functions take the data an experiment's result carries (``figure_data`` of
eco-driving, the plant traces that eco-heating's ``write_figures`` re-simulates, the rows of a
combined run); each experiment's ``write_figures(result, out_dir) -> list[Path]`` is a thin call
here and returns every file written (PNG and SVG).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ecoheat_core.stats import mean_ci

DPI = 300
FORMATS = ("png", "svg")
MPS_TO_MPH = 2.23694
PHASE_COLORS = {"green": "#2ca02c", "yellow": "#ffbf00", "red": "#d62728"}
PHASE_LW = 4.0  # points: a signal's phase bar
# eco-driving's trips: (colour, line style, width, legend label)
DRIVING_STYLE = {
    "normal": ("#7f7f7f", "-", 1.4, "normal (SUMO human model)"),
    "eco": ("#1f77b4", "-", 1.6, "eco (EAD planner)"),
    "optimal": ("#9467bd", "--", 1.2, "DP optimum, drivable"),
    "optimal_unconstrained": ("#8c564b", ":", 1.0, "DP optimum, unconstrained"),
    "optimal_equal_time": ("#e377c2", "-.", 1.2, "DP optimum, drivable, at the normal trip's time"),
}
DRIVING_SHORT = {"normal": "normal", "eco": "eco", "optimal": "DP drivable",
                 "optimal_unconstrained": "DP unconstr.", "optimal_equal_time": "DP equal time"}
HEATING_STYLE = {"constant": ("k", "constant 23 C / 40 %"), "eco": ("tab:blue", "eco (paper MPC)"),
                 "eco-predictive": ("tab:red", "eco-predictive")}
CI_NOTE = "error bars: 95 % bootstrap CI of the mean (none for one sample or no spread)"


# ---------------------------------------------------------------------- the style
def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (no display needed)."""
    # lazy: matplotlib (heavy: only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: matplotlib (heavy: only when a figure is drawn)
    import matplotlib.pyplot as plt

    return plt


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize=(8.0, 5.0), **kw):
    """``(fig, axes)`` with constrained layout (room for outside legends and titles)."""
    plt = pyplot()
    return plt.subplots(nrows, ncols, figsize=figsize, layout="constrained", squeeze=False, **kw)


def save(fig, out_dir, stem: str) -> list[Path]:
    """Write ``stem.png`` (``DPI``) and ``stem.svg`` under ``out_dir``, close the figure, return
    the paths. No ``bbox_inches="tight"``: the PNG is exactly figsize x 300 px."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in FORMATS:
        p = out / f"{stem}.{ext}"
        fig.savefig(p, dpi=DPI)
        paths.append(p)
    pyplot().close(fig)
    return paths


def legend_outside(fig, handles=None, labels=None, *, loc: str = "outside upper center",
                   ncols: int | None = None, fontsize: float = 8, **kw):
    """One legend for the whole figure, outside the axes (constrained layout keeps a strip for
    it). Without ``handles``: every labelled artist of the figure's axes, each label once."""
    if handles is None:
        handles, labels = unique_handles(fig.axes)
    elif labels is None:
        labels = [h.get_label() for h in handles]
    if not handles:
        return None
    if ncols is None:
        ncols = len(handles) if "right" not in loc and "left" not in loc else 1
        ncols = min(ncols, 4)
    return fig.legend(handles, labels, loc=loc, ncols=ncols, fontsize=fontsize, frameon=False,
                      **kw)


def unique_handles(axes) -> tuple[list, list[str]]:
    """The labelled artists of ``axes``, each label once, in order of appearance."""
    seen, hs, ls = set(), [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in seen and not lab.startswith("_"):
                seen.add(lab)
                hs.append(h)
                ls.append(lab)
    return hs, ls


def plural(n: int, singular: str, plural_form: str | None = None) -> str:
    """``"1 trip pair"``, ``"2 trip pairs"``."""
    return f"{n} {singular if n == 1 else (plural_form or singular + 's')}"


# ---------------------------------------------------------------------- confidence intervals
def has_spread(n: int, lo: float, hi: float) -> bool:
    """An interval worth drawing: more than one sample and a width above rounding."""
    return n > 1 and math.isfinite(lo) and math.isfinite(hi) and hi - lo > 1e-9 * max(1.0, abs(hi))


def errorbars(ax, x, means, cis, ns, **kw):
    """Error bars from ``cis`` = [(lo, hi), ...] at the points with a spread only (``has_spread``);
    the points themselves are not drawn. Returns the container or None."""
    sel = [i for i, (c, n) in enumerate(zip(cis, ns)) if has_spread(n, *c)]
    if not sel:
        return None
    xs = np.asarray([x[i] for i in sel], float)
    m = np.asarray([means[i] for i in sel], float)
    lo = np.asarray([cis[i][0] for i in sel], float)
    hi = np.asarray([cis[i][1] for i in sel], float)
    opts = {"fmt": "none", "ecolor": "k", "elinewidth": 1.0, "capsize": 4, "label": "_ci"}
    opts.update(kw)
    return ax.errorbar(xs, m, yerr=[np.maximum(m - lo, 0.0), np.maximum(hi - m, 0.0)], **opts)


def line_with_ci(ax, x, means, cis, ns, *, label: str, **kw):
    """A line with markers through the means, error bars where there is a spread."""
    (ln,) = ax.plot(x, means, marker="o", label=label, **kw)
    errorbars(ax, x, means, cis, ns, ecolor=ln.get_color(), capsize=4)
    return ln


def bars_with_ci(ax, x, stats: Sequence[dict], *, width: float = 0.7, color=None, label=None,
                 annotate: bool = True, fmt: str = "{:.1f}", empty: str = "no data"):
    """Bars of ``stats[i]["mean"]`` (``mean_ci`` dicts) with their CI where there is a spread;
    a bar without data (n = 0) is left out and marked ``empty``. ``annotate``: the mean and n
    above each bar."""
    x = np.asarray(x, float)
    means = [s["mean"] for s in stats]
    ok = [i for i, s in enumerate(stats) if s["n"] > 0 and math.isfinite(s["mean"])]
    cols = color if isinstance(color, (list, tuple)) else [color] * len(stats)
    bars = ax.bar(x[ok], [means[i] for i in ok], width, color=[cols[i] for i in ok],
                  label=label)
    errorbars(ax, x, means, [s["ci95"] for s in stats], [s["n"] for s in stats])
    if annotate:
        for i, s in enumerate(stats):
            if i in ok:
                top = max(s["mean"], s["ci95"][1] if has_spread(s["n"], *s["ci95"]) else s["mean"])
                bot = min(s["mean"], s["ci95"][0] if has_spread(s["n"], *s["ci95"]) else s["mean"])
                y, va = (top, "bottom") if s["mean"] >= 0 else (bot, "top")
                ax.annotate(f"{fmt.format(s['mean'])}\nn={s['n']}", (x[i], y),
                            xytext=(0, 2 if va == "bottom" else -2), textcoords="offset points",
                            ha="center", va=va, fontsize=7)
            else:  # mid-height of the axes, whichever the sign of the other bars
                ax.text(x[i], 0.5, empty, transform=ax.get_xaxis_transform(), ha="center",
                        va="center", fontsize=7, color="0.4", rotation=90)
    lo, hi = ax.get_xlim()  # room for every slot, a bar or not
    ax.set_xlim(min(lo, x.min() - 0.7 * width), max(hi, x.max() + 0.7 * width))
    ax.margins(y=0.2)
    return bars


# ---------------------------------------------------------------------- signal phases
def phase_intervals(sig: dict, t0: float, t1: float) -> list[tuple[float, float, str]]:
    """(start, end, state) of a fixed-time signal's phases within [t0, t1]; ``sig`` has
    ``cycle_s``, ``green_s``, ``yellow_s``, ``offset_s`` (green starts at offset + n cycle)."""
    c, g, y, off = (float(sig[k]) for k in ("cycle_s", "green_s", "yellow_s", "offset_s"))
    out = []
    n = math.floor((t0 - off) / c) - 1
    while off + n * c < t1:
        t_g = off + n * c
        for a, b, st in ((t_g, t_g + g, "green"), (t_g + g, t_g + g + y, "yellow"),
                         (t_g + g + y, t_g + c, "red")):
            a, b = max(a, t0), min(b, t1)
            if b > a:
                out.append((a, b, st))
        n += 1
    return out


def draw_signal_phases(ax, signals: Iterable[dict], t0: float, t1: float, *,
                       time_axis: str = "x", lw: float = PHASE_LW) -> None:
    """Each signal's phases as coloured bars at its stop line (``position_m``): along x at
    height = position when ``time_axis="x"`` (position vs time), along y at x = position when
    ``time_axis="y"`` (time vs position)."""
    for sig in signals:
        pos = float(sig["position_m"])
        for st in PHASE_COLORS:
            iv = [(a, b) for a, b, s in phase_intervals(sig, t0, t1) if s == st]
            if not iv:
                continue
            a, b = np.asarray(iv).T
            if time_axis == "x":
                ax.hlines(np.full(a.size, pos), a, b, colors=PHASE_COLORS[st], lw=lw, zorder=1,
                          label="_phase")
            else:
                ax.vlines(np.full(a.size, pos), a, b, colors=PHASE_COLORS[st], lw=lw, zorder=1,
                          label="_phase")


def phase_handles() -> list:
    """Legend entries for the phase bars."""
    # lazy: matplotlib (heavy: only when a figure is drawn)
    from matplotlib.lines import Line2D

    return [Line2D([], [], color=c, lw=PHASE_LW, label=f"signal phase: {s}")
            for s, c in PHASE_COLORS.items()]


# ---------------------------------------------------------------------- eco-driving
def _position(tr: dict) -> np.ndarray:
    """A trace's position (m from the trip start): ``x_m`` or v integrated over t."""
    if "x_m" in tr:
        return np.asarray(tr["x_m"], float)
    t, v = np.asarray(tr["t_s"], float), np.asarray(tr["v_mps"], float)
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])


def _driving_traces(fd: dict) -> list[tuple[str, dict]]:
    return [(d, fd[d]) for d in DRIVING_STYLE if d in fd and len(fd[d].get("t_s", ())) >= 2]


def eco_driving_speed_time(fd: dict, out_dir) -> list[Path]:
    """Speed profiles over time: the time-space diagram (position vs time, the signal phases at
    each stop line) above speed vs time, for every trip of the pair and both DP optima."""
    traces = _driving_traces(fd)
    t_end = max(float(tr["t_s"][-1]) for _, tr in traces)
    fig, ax = new_figure(2, 1, figsize=(10, 7.5), sharex=True, height_ratios=(1.2, 1.0))
    ax1, ax2 = ax[:, 0]
    draw_signal_phases(ax1, fd["signals"], 0.0, t_end, time_axis="x")
    for d, tr in traces:
        col, ls, lw, lab = DRIVING_STYLE[d]
        ax1.plot(tr["t_s"], _position(tr), color=col, ls=ls, lw=lw, label=lab, zorder=2)
        ax2.plot(tr["t_s"], np.asarray(tr["v_mps"], float) * MPS_TO_MPH, color=col, ls=ls, lw=lw,
                 label=lab)
    ax1.set_ylabel("position along corridor (m)")
    ax1.set_xlim(0.0, t_end)
    if "length_m" in fd:
        ax1.set_ylim(0.0, float(fd["length_m"]) * 1.02)
    _finish_corridor_figure(fig, ax1, ax2, "time (s)",
                            f"Corridor trip, seed {fd.get('seed', '?')}: speed over time, signal "
                            "phases at the stop lines")
    return save(fig, out_dir, "eco_driving_speed_profile")


def _finish_corridor_figure(fig, ax1, ax2, x_label: str, title: str) -> None:
    """The two corridor panels' common finish: the speed axis, grids, one legend outside the
    data (the traces and the signal phases) and the title."""
    ax2.set_xlabel(x_label)
    ax2.set_ylabel("speed (mph)")
    ax2.set_ylim(bottom=0.0)
    for a in (ax1, ax2):
        a.grid(alpha=0.3)
    hs, ls_ = unique_handles([ax1, ax2])
    ph = phase_handles()
    legend_outside(fig, hs + ph, ls_ + [h.get_label() for h in ph], ncols=4)
    ax1.set_title(title, fontsize=10)


def eco_driving_speed_distance(fd: dict, out_dir) -> list[Path]:
    """Speed profiles over distance: time vs position (the signal phases as bars at each stop
    line) above speed vs position."""
    traces = _driving_traces(fd)
    t_end = max(float(tr["t_s"][-1]) for _, tr in traces)
    fig, ax = new_figure(2, 1, figsize=(10, 7.5), sharex=True, height_ratios=(1.2, 1.0))
    ax1, ax2 = ax[:, 0]
    draw_signal_phases(ax1, fd["signals"], 0.0, t_end, time_axis="y")
    for sig in fd["signals"]:
        ax2.axvline(float(sig["position_m"]), color="0.75", lw=0.8, ls="--", zorder=0,
                    label="stop line")
    for d, tr in traces:
        col, ls, lw, lab = DRIVING_STYLE[d]
        x = _position(tr)
        ax1.plot(x, tr["t_s"], color=col, ls=ls, lw=lw, label=lab, zorder=2)
        ax2.plot(x, np.asarray(tr["v_mps"], float) * MPS_TO_MPH, color=col, ls=ls, lw=lw, label=lab)
    ax1.set_ylabel("time (s)")
    ax1.set_ylim(0.0, t_end)
    x_max = float(fd.get("length_m") or max(float(_position(tr)[-1]) for _, tr in traces))
    ax1.set_xlim(0.0, x_max * 1.01)
    _finish_corridor_figure(fig, ax1, ax2, "position along corridor (m)",
                            f"Corridor trip, seed {fd.get('seed', '?')}: speed over distance, "
                            "signal phases at the stop lines")
    return save(fig, out_dir, "eco_driving_speed_distance")


def _pair_savings(rows: list[dict], driving: str) -> list[float]:
    """Per seed: the saving of trip ``driving`` over the same seed's normal trip, %."""
    by: dict = {}
    for r in rows:
        by.setdefault(r["seed"], {})[r["driving"]] = r["e_eq_mj"]
    return [100.0 * (1.0 - b[driving] / b["normal"]) for b in by.values()
            if driving in b and "normal" in b and b["normal"]]


def eco_driving_savings(result: dict, out_dir) -> list[Path]:
    """E_eq per trip and the savings against normal driving, means with 95 % CIs over the pairs."""
    rows = result.get("runs", [])
    kinds = [d for d in DRIVING_STYLE if any(r["driving"] == d for r in rows)]
    fig, ax = new_figure(1, 2, figsize=(11, 4.6))
    ax1, ax2 = ax[0]
    e = [mean_ci([r["e_eq_mj"] for r in rows if r["driving"] == d]) for d in kinds]
    bars_with_ci(ax1, np.arange(len(kinds)), e, color=[DRIVING_STYLE[d][0] for d in kinds],
                 fmt="{:.2f}")
    ax1.set_xticks(np.arange(len(kinds)), [DRIVING_SHORT[d] for d in kinds])
    ax1.set_ylabel("E_eq per trip (MJ)")
    ax1.set_title("Energy per trip", fontsize=10)
    names = [d for d in kinds if d != "normal"]
    sav = [mean_ci(_pair_savings(rows, d)) for d in names]
    ci_key = {"eco": "saving_pct_ci95"}
    for d, s in zip(names, sav):  # the result's own figures where it has them (same method)
        if d in ci_key and result.get(ci_key[d]) is not None \
                and s["n"] == result.get("pairs", s["n"]):
            s["mean"], s["ci95"] = float(result["saving_pct_mean"]), tuple(result[ci_key[d]])
    bars_with_ci(ax2, np.arange(len(names)), sav, color=[DRIVING_STYLE[d][0] for d in names])
    ax2.set_xticks(np.arange(len(names)), [DRIVING_SHORT[d] for d in names])
    ax2.axhline(0, color="k", lw=0.8)
    ax2.set_ylabel("E_eq saving vs normal (%)")
    n = len(_pair_savings(rows, "eco"))
    ax2.set_title(f"Saving vs normal over {plural(n, 'trip pair')}", fontsize=10)
    fig.supxlabel(CI_NOTE, fontsize=8, color="0.3")
    return save(fig, out_dir, "eco_driving_savings")


def eco_driving_front(result: dict, out_dir) -> list[Path]:
    """The energy-time front: per cruise-speed setting of the planner, the mean saving against
    the mean trip time (95 % CIs: of the saving, and of the trip-time difference to the human,
    drawn about the setting's mean time), the human's point (no saving, its trip time), the
    trip times a driver accepts (<= 3 % over the human's) shaded, the paper's measured saving
    as a line."""
    pts = result["front"]
    human = result["front_human"]
    t_h = float(human["trip_time_s_mean"])
    fig, ax = new_figure(1, 1, figsize=(8.0, 5.2))
    a = ax[0, 0]
    t = np.array([p["trip_time_s_mean"] for p in pts])
    y = np.array([p["saving_pct_mean"] for p in pts])
    y_err = np.array([[m - p["saving_pct_ci95"][0], p["saving_pct_ci95"][1] - m]
                      for p, m in zip(pts, y)]).T
    dt = np.array([p["trip_time_diff_s_mean"] for p in pts])
    x_err = np.array([[d - p["trip_time_diff_s_ci95"][0], p["trip_time_diff_s_ci95"][1] - d]
                      for p, d in zip(pts, dt)]).T
    a.axvspan(t_h, t_h * 1.03, color="#2ca02c", alpha=0.12, label="<= 3 % over the human's time")
    a.errorbar(t, y, xerr=np.clip(x_err, 0, None), yerr=np.clip(y_err, 0, None), fmt="o-",
               color=DRIVING_STYLE["eco"][0], capsize=3, label="eco planner, by cruise preference")
    for p, ti, yi in zip(pts, t, y):
        a.annotate(f"{p['eco_cruise_mps'] * MPS_TO_MPH:.0f} mph" + (" (default)" if p["default"]
                                                                   else ""),
                   (ti, yi), textcoords="offset points", xytext=(6, 6), fontsize=8)
    a.plot([t_h], [0.0], "s", color=DRIVING_STYLE["normal"][0], label="the human (normal)")
    a.axhline(float(result.get("paper_saving_pct", 14.5)), color="k", ls="--", lw=0.9,
              label="paper, measured (14.5 %)")
    a.axhline(0.0, color="0.5", lw=0.6)
    a.set_xlabel("mean trip time (s)")
    a.set_ylabel("mean E_eq saving vs the human (%)")
    a.grid(alpha=0.3)
    n = max(int(p["pairs"]) for p in pts)
    a.set_title(f"Energy-time front over {plural(n, 'trip pair')}", fontsize=10)
    legend_outside(fig, *unique_handles([a]), ncols=2)
    fig.supxlabel(CI_NOTE, fontsize=8, color="0.3")
    return save(fig, out_dir, "eco_driving_front")


def eco_driving(result: dict, out_dir) -> list[Path]:
    """Every eco-driving figure of a result (``eco_driving.run``)."""
    paths = []
    if result.get("front"):
        paths += eco_driving_front(result, out_dir)
    fd = result.get("figure_data")
    if fd and _driving_traces(fd):
        paths += eco_driving_speed_time(fd, out_dir)
        paths += eco_driving_speed_distance(fd, out_dir)
    if result.get("runs"):
        paths += eco_driving_savings(result, out_dir)
    return paths


# ---------------------------------------------------------------------- eco-heating
def _heating_plot(ax, traces: dict, key: str, scale: float = 1.0) -> None:
    for mode, tr in traces.items():
        if key not in tr:
            continue
        color, label = HEATING_STYLE.get(mode, (None, mode))  # a mode beyond the paper's
        # the baseline wider and beneath: still seen where an eco mode's line lies on it
        lw, z = (2.0, 1.5) if mode == "constant" else (1.0, 2.0)
        ax.plot(tr["t_s"], np.asarray(tr[key], float) * scale, color=color, label=label, lw=lw,
                zorder=z)


def _time_panels(traces: dict, panels, out_dir, stem: str, title: str, *,
                 floor_c: float | None = None) -> list[Path]:
    """Stacked panels against time sharing the x axis; ``panels`` = [(trace key, y label,
    scale)], key "speed" = the commanded speed of the constant-heating trip."""
    fig, ax = new_figure(len(panels), 1, figsize=(8.5, 1.7 * len(panels) + 1.2), sharex=True)
    ax = ax[:, 0]
    first = next(iter(traces.values()))
    for a, (key, ylabel, scale) in zip(ax, panels):
        if key == "speed":
            v = first.get("v_target_mps", first.get("v_mps"))
            a.plot(first["t_s"], np.asarray(v, float) * MPS_TO_MPH, color="0.5", lw=1.0,
                   label="speed profile")
        else:
            _heating_plot(a, traces, key, scale)
        if key == "cabin_c" and floor_c is not None:
            a.axhline(floor_c, color="0.6", lw=0.8, ls="--", label=f"comfort floor {floor_c:g} C")
        a.set_ylabel(ylabel)
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("time (s)")
    ax[-1].set_xlim(min(0.0, float(first["t_s"][0])), float(first["t_s"][-1]))
    legend_outside(fig)
    ax[0].set_title(title, fontsize=10)
    return save(fig, out_dir, stem)


def _fmt_c(a: float) -> str:
    return f"{a:+g} C" if a else "0 C"


def eco_heating_traces(traces: dict, out_dir, *, label: str = "",
                       floor_c: float = 18.0) -> list[Path]:
    """The paper's time figures from ``traces[ambient_c][mode]`` (plant trace dicts): T_sp, W_bl,
    coolant and cabin at -8 C; engine speed and coolant at -8 C; SOC and engine speed at -11 C;
    the +6 C pair. A case whose ambient is missing is left out."""
    paths = []
    trip = f" ({label})" if label else ""
    if -8.0 in traces:
        paths += _time_panels(traces[-8.0], [("speed", "speed (mph)", 1.0),
                                             ("tsp_c", "T_sp (C)", 1.0),
                                             ("w_bl_pct", "W_bl (%)", 1.0),
                                             ("coolant_c", "coolant (C)", 1.0),
                                             ("cabin_c", "cabin air (C)", 1.0)],
                              out_dir, "eco_heating_inputs_m8",
                              f"HVAC inputs, coolant and cabin at -8 C{trip}", floor_c=floor_c)
        paths += _time_panels(traces[-8.0], [("speed", "speed (mph)", 1.0),
                                             ("engine_speed_rpm", "engine speed (rpm)", 1.0),
                                             ("coolant_c", "coolant (C)", 1.0)],
                              out_dir, "eco_heating_engine_coolant_m8",
                              f"Engine speed and coolant at -8 C{trip}")
    if -11.0 in traces:
        paths += _time_panels(traces[-11.0], [("soc", "SOC", 1.0),
                                              ("engine_speed_rpm", "engine speed (rpm)", 1.0)],
                              out_dir, "eco_heating_soc_engine_m11",
                              f"SOC and engine speed at -11 C{trip}")
    if 6.0 in traces:
        paths += _time_panels(traces[6.0], [("soc", "SOC", 1.0),
                                            ("engine_speed_rpm", "engine speed (rpm)", 1.0),
                                            ("coolant_c", "coolant (C)", 1.0),
                                            ("cabin_c", "cabin air (C)", 1.0)],
                              out_dir, "eco_heating_p6", f"The +6 C pair{trip}", floor_c=floor_c)
    return paths


GROUP_NAMES = {"le_m5": "<= -5 C", "m5_0": "-5..0 C", "gt_0": "> 0 C"}
HEATING_SAVING_KEYS = {"eco": "", "eco-predictive": "predictive_"}  # mode -> key prefix


def eco_heating_savings(result: dict, out_dir) -> list[Path]:
    """E_eq saving and E_DAHE change against constant heating by ambient group, means with 95 %
    CIs over the pairs at parity (``result["pairs"]``)."""
    pairs = result.get("pairs") or []
    groups = list(GROUP_NAMES)
    x = np.arange(len(groups))
    w = 0.38
    fig, ax = new_figure(1, 2, figsize=(10, 4.4))
    counts = []
    for j, (mode, key) in enumerate(HEATING_SAVING_KEYS.items()):
        at = [p for p in pairs if p.get(f"{key}parity_ok")]
        color, label = HEATING_STYLE[mode]
        for a, metric in zip(ax[0], ("saving_pct", "e_dahe_change_pct")):
            st = [mean_ci([p[f"{key}{metric}"] for p in at if p["group"] == g]) for g in groups]
            bars_with_ci(a, x + (j - 0.5) * w, st, width=w, color=color, empty="none at parity",
                         label=f"{label}, at parity" if metric == "saving_pct" else "_nolegend_")
        counts.append(f"{mode}: {plural(len(at), 'pair')} at parity of {len(pairs)}")
    for a, lab in zip(ax[0], ("E_eq saving vs constant (%)", "E_DAHE change vs constant (%)")):
        a.set_xticks(x, [GROUP_NAMES[g] for g in groups])
        a.set_xlabel("ambient")
        a.set_ylabel(lab)
        a.axhline(0, color="k", lw=0.6)
    legend_outside(fig)
    fig.supxlabel("; ".join(counts) + ". " + CI_NOTE, fontsize=8, color="0.3")
    return save(fig, out_dir, "eco_heating_savings_by_group")


# ---------------------------------------------------------------------- combined
COMBINED_BARS = (("saving_pct", "eco + eco heating\nvs normal + constant", "tab:blue"),
                 ("predictive_saving_pct", "eco + eco-predictive\nvs normal + constant", "tab:red"),
                 ("eco_driving_saving_pct", "eco-driving alone\n(constant heating)", "#7f7f7f"),
                 ("eco_heating_saving_pct", "eco heating alone\n(on the eco trip)", "#17becf"),
                 ("predictive_eco_heating_saving_pct", "eco-predictive alone\n(on the eco trip)",
                  "#ff7f0e"),
                 ("bank_saving_pct", "eco + eco-bank\nvs normal + constant", "tab:green"),
                 ("bank_eco_heating_saving_pct", "eco-bank alone\n(on the eco trip)", "#98df8a"))


def combined_savings(result: dict, out_dir) -> list[Path]:
    """The combined saving and its decomposition, means with 95 % CIs over the runs, the
    paper's target beside."""
    rows = result.get("runs") or []
    stats = [mean_ci([r.get(k) for r in rows]) for k, _, _ in COMBINED_BARS]
    fig, ax = new_figure(1, 1, figsize=(11, 4.8))
    a = ax[0, 0]
    x = np.arange(len(COMBINED_BARS))
    bars_with_ci(a, x, stats, color=[c for _, _, c in COMBINED_BARS])
    a.set_xticks(x, [lab for _, lab, _ in COMBINED_BARS], fontsize=8)
    a.axhline(0, color="k", lw=0.6)
    if result.get("target_pct") is not None:
        a.axhline(float(result["target_pct"]), color="0.4", ls="--", lw=0.9,
                  label=f"paper's combined result (> {result['target_pct']:g} %)")
    a.set_ylabel("E_eq saving (%)")
    amb = sorted({float(r["ambient_c"]) for r in rows if "ambient_c" in r})
    where = f"at {_fmt_c(amb[0])}" if len(amb) == 1 else (f"at {_fmt_c(amb[0])}..{_fmt_c(amb[-1])}"
                                                          if amb else "")
    a.set_title(f"Combined saving over {plural(len(rows), 'run')} {where}", fontsize=10)
    legend_outside(fig)
    fig.supxlabel(CI_NOTE, fontsize=8, color="0.3")
    return save(fig, out_dir, "combined_savings")


# ---------------------------------------------------------------------- sweeps
def sweep_saving_vs(summary: dict, axis: str, xlabel: str, out_dir) -> list[Path]:
    """A sweep's saving against ``axis`` (mean, 95 % CI over seeds), one line per other setting;
    nothing when the axis has fewer than two values."""
    groups = summary.get("groups") or []
    vals = sorted({g[axis] for g in groups if g.get(axis) is not None})
    if len(vals) < 2:
        return []
    fig, ax = new_figure(1, 1, figsize=(7.5, 4.2))
    a = ax[0, 0]
    lines: dict = {}
    for g in groups:
        k = tuple((n, g.get(n)) for n in ("heating", "driving")
                  if n != axis and g.get(n) is not None)
        lines.setdefault(k, []).append(g)
    for k, gs in lines.items():
        gs = sorted((g for g in gs if g.get(axis) is not None), key=lambda g: g[axis])
        line_with_ci(a, [g[axis] for g in gs], [g["saving_pct_mean"] for g in gs],
                     [tuple(g["saving_pct_ci95"]) for g in gs], [g["pairs"] for g in gs],
                     label=", ".join(f"{n} {v}" for n, v in k) or "saving")
    a.axhline(0.0, color="k", lw=0.6)
    a.set_xlabel(xlabel)
    base = summary.get("baseline")
    base = ", ".join(f"{n} {v}" for n, v in base.items()) if isinstance(base, dict) else base
    a.set_ylabel(f"E_eq saving vs {base or 'the baseline'} (%)")
    a.grid(alpha=0.3)
    legend_outside(fig, loc="outside right upper")
    fig.supxlabel("error bars: 95 % bootstrap CI over seeds (none for one seed or no spread)",
                  fontsize=8, color="0.3")
    return save(fig, out_dir, f"saving_vs_{axis}")
