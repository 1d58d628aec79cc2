"""``ecoheat sysid``: regenerate the identified HVAC models (T_ain regression, blower map)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from ecoheat_core.experiments.trips import eco_trajectory_profile
from ecoheat_core.heating.models import TAIN_MODEL_PATH, save_hvac_models
from ecoheat_core.identify.sysid import identify
from ecoheat_server.commands import common

NAME = "sysid"
SHORT_HELP = "identify the T_ain regression and blower map from excitation runs"
HELP = ("Identify the T_ain regression and the blower map from excitation runs of the plant and "
        "write them as data; with --calibrate also the MPC's coolant model and the beta table.")


def command(
    out: Annotated[Path, typer.Option(
        "--out", metavar="FILE", help="model file")] = TAIN_MODEL_PATH,
    seed: Annotated[int, typer.Option("--seed", help="excitation seed")] = 1,
    json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    calibrate: Annotated[bool, typer.Option(
        "--calibrate", help="then re-identify the MPC's coolant model and recalibrate beta for "
                            "E_DAHE parity (minutes)")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def run(args) -> int:
    progress = common.progress_on(getattr(args, "quiet", False))
    stages = 2 if args.calibrate else 1
    cal = None
    with common.progress_bar(progress, total=stages, unit="stage", desc="sysid: identify") as bar, \
            common.chatter_to_stderr(progress):
        models, report = identify(seed=args.seed)
        save_hvac_models(models, args.out, extra=report)
        if bar is not None:
            bar.update(1)
        if args.calibrate:
            if bar is not None:
                bar.set_description("sysid: coolant model, beta (minutes)")
            # lazy: the calibration loads the MPC (OSQP, SciPy: about 0.8 s), only for --calibrate
            from ecoheat_core.identify.calibrate import calibrate_all

            profile, source = eco_trajectory_profile()
            cal = calibrate_all(profile, profile_source=source, progress=progress, save=True)
            if bar is not None:
                bar.update(1)
    t = models.tain
    if args.json:
        print(json.dumps({"a1": t.a1, "a2": t.a2, "a3": t.a3, "a4": t.a4, **report, "path": str(args.out)}))
    else:
        print(f"T_ain = {t.a1:.4f} T_sp + {t.a2:.5f} (T_sp - 15) T_cl + {t.a3:.5f} T_sp^2 + {t.a4:.3f}")
        print(f"  fit RMSE {report['rmse_fit_c']:.2f} C on {report['samples_fit']} samples, "
              f"held-out RMSE {report['rmse_holdout_c']:.2f} C on {report['samples_holdout']}")
        print(f"  blower map {list(models.blower.w_bl_pct)} % -> {list(models.blower.m_bl_kgps)} kg/s")
        print(f"  wrote {args.out}")
    if cal is not None:
        print(json.dumps(cal) if args.json else
              f"  coolant model: engine-on threshold {cal['coolant_model']['engine_on_threshold_c']:.2f} C; "
              f"beta table {cal['beta_table']['beta']} at {cal['beta_table']['v_mph']} mph")
    return 0
