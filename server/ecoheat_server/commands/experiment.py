"""``ecoheat experiment NAME``: the paper's experiments, computed from the simulation."""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Annotated, Literal

import typer

from ecoheat_core.loop.params import RunParams
from ecoheat_core.sweep.run import (  # result_json: the one writer (as sweep's)
    jsonable,
    result_json,
)
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError

# name -> (module, help). Each module has run(**kw) -> dict and, where it makes figures,
# write_figures(result, out_dir) -> list[Path]. eco-driving, combined and eco-heating are grids
# (ecoheat_core/sweep/grids/NAME.toml) run by the sweep's machinery: their run() turns the flags
# into axis overrides, and their EXPERIMENT spec is what `ecoheat sweep` on the grid uses.
EXPERIMENTS = {
    "eco-driving": ("ecoheat_core.experiments.eco_driving", "normal vs eco-driving corridor trips (paper: 14.5 %)"),
    "eco-heating": ("ecoheat_core.experiments.eco_heating", "constant vs eco vs eco-predictive vs eco-bank heating pairs, -11..+7 C (paper: 4.7 %)"),
    "combined": ("ecoheat_core.experiments.combined", "normal + constant vs eco-driving + eco-heating (paper: > 19 %)"),
    "queue-error": ("ecoheat_core.experiments.queue_error", "queue estimator error vs SUMO truth at 10/25/50/100 % penetration"),
}
BULKY_KEYS = ("figure_data", "traces")  # traces kept for the figures, not printed

NAME = "experiment"
SHORT_HELP = "run one of the paper's experiments"
HELP = ("Run one of the paper's experiments through the product's loop and print its result "
        "(docs/eco-driving.md, docs/eco-heating.md).")

ExperimentName = Literal[tuple(sorted(EXPERIMENTS))]


def command(
    name: Annotated[ExperimentName, typer.Argument(
        metavar="NAME", show_default=False,
        help="; ".join(f"{k}: {v[1]}" for k, v in EXPERIMENTS.items()))],
    runs: Annotated[int | None, typer.Option(
        "--runs", show_default=False,
        help="number of seeded trips (pairs) where the experiment takes it")] = None,
    seed: common.config_option(RunParams, "seed", help="first seed") = 0,
    penetration: common.config_option(
        RunParams, "penetration", optional=True, show_default=False,
        help="eco-driving, combined: connected share of the corridor's traffic") = None,
    cold_start: Annotated[bool, typer.Option(
        "--cold-start", help=common.COLD_START_HELP + "; eco-heating: its cold-start trip set "
                             "(or the --profile trip) only")] = False,
    soak_min: common.config_option(RunParams, "soak_min", metavar="M", show_default=False,
                                   help=common.SOAK_MIN_HELP, note="eco-driving, combined") = None,
    json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", show_default=False,
        help="write result.json, the figures (PNG) and every trip's tick log "
             "(ticks/*.jsonl.gz, replayable) here; eco-driving, combined, eco-heating: also "
             "their sweep's rows (rows/, results.parquet), so that a rerun resumes")] = None,
    profile: Annotated[str | None, typer.Option(
        "--profile", metavar=common.PROFILE_METAVAR, show_default=False,
        help="eco-heating: drive this profile (" + common.PROFILE_HELP + ") instead of the "
             "corridor eco-trajectory (its third stop is extended all the same); beta is then "
             "calibrated to E_DAHE parity on that profile first")] = None,
    bound: Annotated[bool, typer.Option(
        "--bound", help="eco-heating: the bound table instead (issue 31; docs/eco-heating.md): "
                        "per plant setting (params/<variant>.toml), on the city family at -8 "
                        "and -11 C, the free-heat ceiling, the oracle's and the MPC modes' "
                        "saving at parity")] = False,
    workers: Annotated[int | None, typer.Option(
        "--workers", metavar="N", show_default=False,
        help="eco-driving, combined, eco-heating: worker processes [default: one per core; "
             "--bound: 1]")] = None,
    no_progress: Annotated[bool, typer.Option(
        "--no-progress", help="no progress bar on stderr (as --quiet)")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def _progress(args) -> bool:
    return common.progress_on(getattr(args, "quiet", False) or getattr(args, "no_progress", False))


def _call(name: str, args) -> dict:
    mod = importlib.import_module(EXPERIMENTS[name][0])
    progress = _progress(args)
    common.check_option(RunParams, "seed", args.seed, "--seed")
    penetration = common.check_option(RunParams, "penetration", args.penetration,
                                      "--penetration")
    if penetration is not None:
        if name not in ("eco-driving", "combined"):
            raise CliError(f"--penetration applies to eco-driving and combined, not {name}")
    start = common.start_conditions(args.cold_start, args.soak_min)
    if args.workers is not None:
        if args.workers < 1:
            raise CliError(f"--workers {args.workers} must be >= 1")
        if name == "queue-error":
            raise CliError("--workers applies to eco-driving, combined and eco-heating")
    if name == "queue-error":
        if start["cold_start"] or start["soak_min"] is not None:
            raise CliError("--cold-start/--soak-min do not apply to queue-error (no plant)")
        if args.runs is None:
            return mod.run(seed=args.seed, progress=progress)
        if args.runs < 1:
            raise CliError(f"--runs {args.runs} must be >= 1")
        return mod.run_seeds(seed=args.seed, runs=args.runs, progress=progress)
    # with --out, every trip writes its tick log under OUT/ticks/ (each replays with `ecoheat replay`)
    kw = {"seed": args.seed, "progress": progress, "out_dir": args.out}
    if args.workers is not None:
        kw["workers"] = args.workers
    if name != "eco-heating" and args.bound:
        raise CliError("--bound applies to eco-heating only")
    if name == "eco-heating" and args.bound:
        if args.profile or start["cold_start"] or start["soak_min"] is not None or args.runs:
            raise CliError("--bound takes none of --profile, --cold-start, --soak-min, --runs "
                           "(its trips are the city family at -8 and -11 C)")
        return mod.bound(workers=args.workers or 1, progress=progress)
    if name == "eco-heating":
        if args.runs is not None:
            raise CliError("eco-heating takes no --runs (its pairs are the ambient temperatures)")
        if start["soak_min"] is not None:
            raise CliError("eco-heating takes no --soak-min: its comfort warm-up is defined for a "
                           "warm start (100 s) and a cold start (until constant heating's cabin "
                           "reaches 18 C); use --cold-start")
        if start["cold_start"]:
            kw["cold_start"] = True
            if not args.profile:
                kw["sets"] = ("cold-start",)
        if args.profile:
            prof = common.load_profile(args.profile)  # the same choices and errors as simulate's
            kw["profile"] = args.profile  # the grid's trip: the name, or the file
            # the paper's rule on any trip: beta calibrated to E_DAHE parity on that trip
            # lazy: the calibration loads the MPC (OSQP, SciPy: about 0.8 s), only for --profile
            from ecoheat_core.identify.calibrate import calibrate_beta

            kw["beta"] = calibrate_beta(profile=(prof.t_s, prof.v_mps), progress=progress,
                                        save=False)
            # (the grid carries this beta, its trips in their parameters: their logs replay)
        return mod.run(**kw)
    if args.profile:
        raise CliError("--profile applies to eco-heating only")
    if args.runs is not None:
        if args.runs < 1:
            raise CliError(f"--runs {args.runs} must be >= 1")
        kw["runs"] = args.runs
    if penetration is not None:
        kw["penetration"] = penetration
    kw.update(start)
    return mod.run(**kw)


def _paper_protocol_lines(pp: dict | None) -> list[str]:
    if not pp:
        return []
    e, n = pp["speed_error_mph"]["eco"], pp["speed_error_mph"]["normal"]
    return [f"  the paper's protocol (both trajectories followed by one person): saving "
            f"{pp['saving_pct_mean']:.1f} +/- {pp['saving_pct_std']:.1f} %; speed error eco "
            f"{e['mean_abs']:.2f} / {e['std']:.2f} mph, normal {n['mean_abs']:.2f} / {n['std']:.2f} mph "
            f"(paper: eco 1.1-1.4 / 1.9-2.2, normal 1.5-1.9 / 2.4-3.3)"]


def _aa_lines(aa: dict | None) -> list[str]:
    if not aa or not aa.get("n"):
        return []
    w = aa["worst_abs_diff_pct"]
    return [f"  A/A (each arm's brain in the other arm's trip): worst |E_eq difference| "
            f"{w['aa_eco_in_normal']:.3f} % / {w['aa_normal_in_eco']:.3f} % over {aa['n']} seeds "
            f"({'within' if aa['within_1pct'] else 'NOT within'} 1 %)"]


def _front_lines(r: dict) -> list[str]:
    """The energy-time front: per cruise setting its saving and trip time over the human's."""
    pts = r.get("front") or []
    if not pts:
        return []
    out = [f"  energy-time front (cruise preference; the human's trip "
           f"{r['front_human']['trip_time_s_mean']:.0f} s):"]
    for p in pts:
        lo, hi = p["saving_pct_ci95"]
        out.append(f"    {p['eco_cruise_mps']:5.2f} m/s{' (default)' if p['default'] else '':10}: "
                   f"saving {p['saving_pct_mean']:5.1f} % (CI {lo:.1f}-{hi:.1f}), trip "
                   f"{p['trip_time_s_mean']:.0f} s ({p['time_over_human_pct']:+.1f} % over the human)")
    return out


def _equal_time_lines(r: dict) -> list[str]:
    if r.get("optimal_saving_equal_time_pct") is None:
        return []
    t = r["trip_time_s"].get("optimal_equal_time", {}).get("mean", float("nan"))
    return [f"  at the normal trip's time (DP {t:.0f} s): optimal saving "
            f"{r['optimal_saving_equal_time_pct']:.1f} %; planner reaches "
            f"{r['share_of_optimum_equal_time']:.2f} of it"]


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:+.2f}"


def _summary_lines(name: str, r: dict) -> list[str]:
    if name == "eco-driving":
        return [f"eco-driving over {len([x for x in r['runs'] if x['driving'] == 'eco'])} seeded trip pairs "
                f"at {r['ambient_c']:+.0f} C (constant heating):",
                f"  E_eq normal {r['normal_e_eq_mj_mean']:.2f} MJ, eco {r['eco_e_eq_mj_mean']:.2f} MJ",
                f"  saving {r['saving_pct_mean']:.1f} +/- {r['saving_pct_std']:.1f} %  (paper: 14.5 % measured, 13-18 % simulated)",
                f"  trip time normal {r['trip_time_s']['normal']['mean']:.0f} s, eco {r['trip_time_s']['eco']['mean']:.0f} s",
                f"  optimal (DP) saving {r['optimal_saving_pct']:.1f} %; planner reaches {r['share_of_optimal']:.2f} of it"] \
            + _equal_time_lines(r) \
            + _aa_lines(r.get("aa_check")) \
            + _front_lines(r) \
            + _paper_protocol_lines(r.get("paper_protocol"))
    if name == "eco-heating" and "bound" in r:
        lines = [f"eco-heating bound ({', '.join(r['config']['trips'][:1])}.. at "
                 f"{r['config']['ambients_c']} C): ceiling / oracle / MPC modes at parity"]
        for k, row in r["bound"].items():
            modes = ", ".join(f"{m} {_fmt(row[m]['saving_pct_mean_at_parity'])} % "
                              f"({row[m]['n_at_parity']} of {row['n']}, share {_fmt(row[m]['share_of_oracle'])}, "
                              f"idle avoided {_fmt(row[m]['idle_fuel_avoided_pct'])} %)"
                              for m in r["config"]["modes"])
            lines.append(f"  {k}: ceiling {_fmt(row['free_heat_ceiling_pct_mean'])} %, oracle "
                         f"{_fmt(row['oracle']['saving_pct_mean'])} % (idle avoided "
                         f"{_fmt(row['oracle']['idle_fuel_avoided_pct'])} %); {modes}")
        return lines
    if name == "eco-heating":
        lines = [f"eco-heating over {len(r['pairs'])} pairs (constant vs eco vs eco-predictive vs eco-bank), eco-trajectory with a stop extended:"]
        for p in r["pairs"]:
            lines.append(f"  {p['ambient_c']:+5.1f} C [{p['group']:>8}]: eco {p['saving_pct']:+5.2f} % (E_DAHE {p['e_dahe_change_pct']:+5.1f} %), "
                         f"predictive {p['predictive_saving_pct']:+5.2f} % (E_DAHE {p['predictive_e_dahe_change_pct']:+5.1f} %)")
        lines.append(f"  mean saving: eco {r['saving_pct_mean']:.2f} %, predictive {r['predictive_saving_pct_mean']:.2f} % (paper: 4.7 %)")
        for m, f in (r.get("per_mode") or {}).items():
            lines.append(f"  {m}: {f['n_at_parity']} of {f['n']} at parity, saving at parity {_fmt(f['saving_pct_mean_at_parity'])} %, "
                         f"idle fuel avoided {_fmt(f['heat_idle_fuel_avoided_pct_at_parity'])} %, free-heat ceiling "
                         f"{_fmt(f['free_heat_ceiling_pct_mean_at_parity'])} % (share {_fmt(f['share_of_ceiling_at_parity'])})")
        if "heat_idle_fuel_avoided_pct" in r:
            lines.append(f"  heat-forced idle fuel avoided: {r['heat_idle_fuel_avoided_pct']}")
        return lines
    if name == "combined":
        tt = r.get("trip_time_s") or {}
        times = (f"; trip time normal {tt['normal_constant']:.0f} s, eco {tt['eco_eco']:.0f} s"
                 if "normal_constant" in tt and "eco_eco" in tt else "")
        return [f"combined (normal + constant vs eco-driving + eco-heating): saving {r['saving_pct']:.1f} % (paper: > 19 %){times}"]
    if name == "queue-error" and "by_penetration" in r:
        lines = [f"queue estimator vs SUMO's truth over seeds {r['seeds'][0]}-{r['seeds'][-1]}:"]
        for pen, st in r["by_penetration"].items():
            q, g = st["queue_now_rel_pct"], st["green_start_mae_m"]
            lines.append(f"  {pen:>4}: standing queue {q['mean']:.1f} +/- {q['std']:.1f} % relative "
                         f"(CI {q['ci95'][0]:.1f}-{q['ci95'][1]:.1f}, pooled {st['queue_now_rel_pct_pooled']:.1f} %); "
                         f"green start 30 s ahead {g['mean']:.1f} m")
        gr = r["green_start_mae_ratio"]
        lines.append(f"  green-start error {gr['of']}: {gr['of_means']:.2f} of the means; "
                     f"<= 0.5 on {gr['seeds_at_most_half']} of {len(gr['by_seed'])} seeds")
        return lines
    if "saving_pct" in r:
        return [f"{name}: saving {r['saving_pct']:.1f} %"]
    if "saving_pct_mean" in r:
        return [f"{name}: mean saving {r['saving_pct_mean']:.1f} %"]
    return [json.dumps(jsonable(r), indent=1)]


def run(args) -> int:
    if args.name not in EXPERIMENTS:
        raise CliError(f"unknown experiment {args.name!r} (one of {', '.join(sorted(EXPERIMENTS))})")
    try:
        # the experiments print their progress lines to stdout: on a terminal they go to
        # stderr above the bars, so stdout keeps only the result (--json stays parseable)
        with common.chatter_to_stderr(_progress(args)):
            result = _call(args.name, args)
    except (ValueError, RuntimeError) as exc:
        raise CliError(f"experiment {args.name}: {exc}") from None
    printable = {k: v for k, v in result.items() if k not in BULKY_KEYS}
    if args.out is not None:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "result.json").write_text(result_json(result))
            mod = importlib.import_module(EXPERIMENTS[args.name][0])
            figures = (mod.write_figures(result, args.out)
                       if hasattr(mod, "write_figures") and "bound" not in result else [])
        except OSError as exc:
            raise CliError(f"cannot write to {args.out}: {exc}") from None
    if args.json:
        print(json.dumps(jsonable(printable)))
    else:
        print("\n".join(_summary_lines(args.name, printable)))
        if args.out is not None:
            print(f"  wrote {args.out}/result.json" + "".join(f", {Path(f).name}" for f in figures))
    return 0
