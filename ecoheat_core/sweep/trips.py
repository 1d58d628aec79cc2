"""What a grid's trips are and how each runs: the sweep's one extension point.

A grid's task names a trip kind (``corridor``, ``profile:NAME``, ``file:PATH``, ...) and its
axes' values; a *trip catalog* turns it into the trip's ``RunParams``, runs it through the loop
and says what a task that depends on it receives. The sweep itself knows no experiment: the
loop's own trips are ``LoopTrips`` (a corridor arm, a profile); the experiments declare theirs
by extending it (``experiments.tasks.TRIPS``: the DP optima, the followed trajectories, the
A/A check, the eco-trajectory), and whoever runs a grid hands it the catalog it was parsed with.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ecoheat_core import energy, figures
from ecoheat_core.heating.beta import BetaTable
from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.run import TripRun, profile_params, run_trip
from ecoheat_core.loop.scenarios import DRIVING_MODES
from ecoheat_core.profiles import eco_heating_profile, profile_by_name_or_path

TICK_LOG_SUFFIX = ".jsonl.gz"


def trip_key(params: RunParams) -> str:
    """A short, file-safe name of a trip (its full key is the parameters in its log header)."""
    parts = [params.scenario]
    if params.scenario == "corridor":
        parts.append(params.driving)
    elif params.profile:
        parts.append(Path(params.profile).stem)
    parts += [params.heating, f"{params.ambient_c:+g}C", f"seed{params.seed}"]
    return "-".join(p.replace("/", "_") for p in parts)


def run_keyed(params: RunParams, *, out_dir: str | Path | None = None, key: str | None = None,
              record_trace: bool = False) -> TripRun:
    """One trip through the loop; with ``out_dir`` its tick log is ``out_dir/ticks/KEY.jsonl.gz``
    (the summary's ``tick_log``)."""
    log = None
    if out_dir is not None:
        log = Path(out_dir) / "ticks" / f"{key or trip_key(params)}{TICK_LOG_SUFFIX}"
    return run_trip(params, log_path=log, record_trace=record_trace)


def corridor_params(driving: str, seed: int, *, ambient_c: float = -5.0,
                    heating: str = "constant", penetration: float = RunParams.penetration,
                    cold_start: bool = False, soak_min: float | None = None) -> RunParams:
    return RunParams(scenario="corridor", driving=driving, seed=seed, ambient_c=ambient_c,
                     heating=heating, penetration=penetration, cold_start=cold_start,
                     soak_min=soak_min)


class LoopTrips:
    """The loop's own trips: a corridor arm (``driving`` one of the loop's modes) or a profile
    (built-in, ``city-family-N`` or a CSV file), none depending on another."""

    kinds: tuple[str, ...] = ("corridor", "profile", "file")
    drivings: tuple[str, ...] = tuple(DRIVING_MODES)
    experiments: tuple[str, ...] = ()  # the experiments a grid may name

    def dependency(self, settings: dict, trip: str, defaults: dict) -> tuple[dict, str] | None:
        """The (settings, trip) of the task this one needs, or ``None``."""
        return None

    def derived(self, driving: str) -> bool:
        """A driving value that is not an arm's own trip (it brings its own dependency)."""
        return False

    def params(self, task, payload: dict | None) -> tuple[RunParams, dict]:
        """The trip's ``RunParams`` and what was computed on the way (``info``). Every trip
        starts at the SOC the plant's supervisor holds on the identified trip at its ambient
        (``energy.BatteryRate.soc_cs_at``), unless its parameters name one."""
        params, info = self._params(task, payload)
        return self.start_soc(params), info

    @staticmethod
    def start_soc(params: RunParams) -> RunParams:
        """``params`` with the start SOC every trip has unless its parameters name one."""
        if params.soc0 is None:
            soc = energy.battery_rate(params.vehicle).soc_cs_at(params.ambient_c)
            params = dataclasses.replace(params, soc0=round(soc, 4))
        return params

    def _params(self, task, payload: dict | None) -> tuple[RunParams, dict]:
        s = task.as_dict()
        kind, _, arg = task.trip.partition(":")
        if kind == "corridor":
            p = corridor_params(s["driving"], int(s["seed"]), ambient_c=float(s["ambient_c"]),
                                heating=s["heating"], penetration=float(s["penetration"]))
            return dataclasses.replace(p, **self.start(s)), {}
        spec = s["profile"] if kind == "profile" and not arg else arg
        prof = profile_by_name_or_path(spec)
        t, v, label, note = prof.t_s, prof.v_mps, str(spec), ""
        if s["extend_stop_s"] is not None:  # the eco-heating profile of a given trip
            (t, v), note = eco_heating_profile(t, v, extra_s=s["extend_stop_s"])
        return self.profile_trip(task, t, v, label, note)

    @staticmethod
    def start(s: dict) -> dict:
        """The start the task's axes name (cold, or after a soak)."""
        return {"cold_start": bool(s["cold_start"]), "soak_min": s["soak_min"]}

    def profile_trip(self, task, t, v, label: str, note: str) -> tuple[RunParams, dict]:
        """The parameters of a profile trip at the task's settings (its grid's beta table)."""
        s = task.as_dict()
        beta = None if task.beta is None else BetaTable(v_mph=task.beta[0], beta=task.beta[1])
        return profile_params(t, v, ambient_c=float(s["ambient_c"]), heating=s["heating"],
                              seed=int(s["seed"]), label=label, beta=beta, **self.start(s)), \
            {"profile_note": note, "profile": (t, v)}

    def run(self, task, params: RunParams, *, out_dir: str | None, key: str) -> TripRun:
        return run_keyed(params, out_dir=out_dir, key=key, record_trace=True)

    def payload(self, task, run: TripRun) -> dict | None:
        """What the tasks that depend on this one receive (JSON-ready), or ``None``."""
        return None

    def write_figures(self, summary: dict, out: Path) -> list[Path]:
        """A sweep's figures: saving vs penetration and vs ambient with 95 % CIs, one line per
        other setting, each a 300 dpi PNG and an SVG (``figures``: the one style)."""
        paths = []
        for axis, label in (("penetration", "connected penetration"), ("ambient_c", "ambient, C")):
            paths += figures.sweep_saving_vs(summary, axis, label, out)
        return paths


LOOP_TRIPS = LoopTrips()
