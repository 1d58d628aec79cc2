"""The experiments' trips, declared to the sweep (``sweep.trips``): beyond the loop's own
corridor arms and profiles, the trips that are made from another trip's result.

- ``driving = "optimal"`` / ``"optimal_unconstrained"``: the eco trip's DP optimum (drivable:
  ``trips.dp_optimum``; unconstrained: the plant-best of the unconstrained and the drivable DP's
  optima, ``trips.unconstrained_benchmark``), driven as a profile; needs the eco trip.
- ``"optimal_equal_time"``: the drivable DP optimum at the *normal* trip's time, end speed and
  true-queue windows (the optimum at the human's arrival time); needs the normal trip.
- ``"eco_followed"`` / ``"normal_followed"``: a corridor trip's speed trace driven again as a
  fixed profile by the advice-following person (the paper's protocol); needs that trip.
- ``"normal_wiedemann"``, ...: the baseline's sensitivity rows (another human brain,
  ``RunParams.human_model``).
- ``"aa_eco_in_normal"`` / ``"aa_normal_in_eco"``: the A/A check, one arm's brain recorded and
  driven in the other arm's pipeline; needs the recorded arm's trip.
- ``trip = "eco-trajectory"``: the eco corridor trip's trace, its third stop extended (the
  eco-heating profile); needs the eco corridor trip of its ``trip_seed``.

``TRIPS`` is the catalog every experiment's grid and ``ecoheat sweep`` parse grids with.
"""

from __future__ import annotations

import dataclasses

from ecoheat_core.experiments.trips import (
    DpInfeasible,
    corridor_trip_payload,
    dp_optimum,
    end_state_credit,
    unconstrained_benchmark,
)
from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.run import TripRun, profile_params
from ecoheat_core.profiles import THIRD_STOP_EXTRA_S, eco_heating_profile
from ecoheat_core.sweep.trips import LoopTrips, corridor_params, run_keyed

# the DP optima: the eco trip's (drivable, unconstrained), the drivable one at the normal trip's
# time (each with the arm whose trip it bounds)
DP_DRIVING = ("optimal", "optimal_unconstrained", "optimal_equal_time")
DP_ARM = {"optimal": "eco", "optimal_unconstrained": "eco", "optimal_equal_time": "normal"}
# a corridor trip's speed trace driven again as a fixed profile by the advice-following person:
# the paper's test protocol (a recorded trajectory on the tablet), the trip it follows first
FOLLOWED_DRIVING = {"eco_followed": "eco", "normal_followed": "normal"}
# the baseline's sensitivity rows: corridor trips of another human brain
# (``RunParams.human_model``), each with the arm whose brain it drives
VARIANT_DRIVING = {"normal_wiedemann": ("normal", {"human_model": "wiedemann"}),
                   "normal_w99": ("normal", {"human_model": "w99"}),
                   "normal_krauss": ("normal", {"human_model": "krauss"}),
                   "normal_idm": ("normal", {"human_model": "idm"})}
# the energy-time front: the eco arm at other cruise-speed preferences of the planner
# (``RunParams.eco_cruise_mps``, m/s; the default's own trips are the eco arm's), each beside
# the same seed's normal trip
FRONT_CRUISE_MPS = (12.5, 15.0, 16.0, 17.0)  # the default cruises at the limit (17.88 m/s)
FRONT_DRIVING = {f"eco_cruise_{v:g}": ("eco", {"eco_cruise_mps": v}) for v in FRONT_CRUISE_MPS}
VARIANT_DRIVING.update(FRONT_DRIVING)
# the A/A check: each arm's brain, recorded, driven in the other arm (needs the recorded arm's
# trip first, as the followed trajectories do): name -> (the recorded arm, the arm driven)
AA_DRIVING = {"aa_eco_in_normal": ("eco", "normal"), "aa_normal_in_eco": ("normal", "eco")}
DEPENDENT_DRIVING = {**FOLLOWED_DRIVING, **{k: v[0] for k, v in AA_DRIVING.items()}}
# corridor drivings that are not an arm's own trip
DERIVED_DRIVING = (*DP_DRIVING, *DEPENDENT_DRIVING, *VARIANT_DRIVING)
EXPERIMENTS = ("eco-driving", "combined", "eco-heating")  # grids that name one (their modules:
# commands/experiment.py's table, each with an ``EXPERIMENT`` spec)


class ExperimentTrips(LoopTrips):
    kinds = (*LoopTrips.kinds, "eco-trajectory")
    drivings = (*LoopTrips.drivings, *DERIVED_DRIVING)
    experiments = EXPERIMENTS

    def derived(self, driving: str) -> bool:
        return driving in DERIVED_DRIVING

    def dependency(self, s: dict, trip: str, defaults: dict) -> tuple[dict, str] | None:
        """The DP optima need the eco trip of the same settings (the equal-time one the normal
        trip), a followed trajectory or an A/A trip the arm's trip it follows; an eco-trajectory trip the eco corridor trip of its
        ``trip_seed`` (else its seed; warm, constant heating at the default ambient: the
        trajectory, then driven at the task's settings)."""
        if trip == "eco-trajectory":
            ts = s.get("trip_seed")
            return ({"seed": s.get("seed", defaults["seed"]) if ts is None else ts,
                     "penetration": s.get("penetration", defaults["penetration"]),
                     "driving": "eco", "heating": "constant",
                     "ambient_c": defaults["ambient_c"]}, "corridor")
        if s.get("driving") in DP_DRIVING:
            return {**s, "driving": DP_ARM[s["driving"]]}, "corridor"
        if s.get("driving") in DEPENDENT_DRIVING:
            return {**s, "driving": DEPENDENT_DRIVING[s["driving"]]}, "corridor"
        return None

    def _params(self, task, payload: dict | None) -> tuple[RunParams, dict]:
        s = task.as_dict()
        kind = task.trip.partition(":")[0]
        driving = s["driving"]
        if kind == "eco-trajectory":  # the eco corridor trip's trace, its third stop extended
            if not payload or "t_s" not in payload:
                raise RuntimeError("the eco-trajectory trip needs its eco corridor trip's result")
            ts = s["seed"] if s["trip_seed"] is None else s["trip_seed"]
            ext = s["extend_stop_s"]
            (t, v), note = eco_heating_profile(payload["t_s"], payload["v_mps"],
                                               extra_s=THIRD_STOP_EXTRA_S if ext is None else ext)
            return self.profile_trip(task, t, v, f"eco-trajectory-seed{ts}",
                                     f"corridor eco-trajectory (seed {ts}), {note}")
        if kind != "corridor" or driving not in DERIVED_DRIVING:
            return super()._params(task, payload)
        arm_params = (lambda arm: corridor_params(
            arm, int(s["seed"]), ambient_c=float(s["ambient_c"]), heating=s["heating"],
            penetration=float(s["penetration"])))
        if driving in VARIANT_DRIVING:  # the sensitivity rows
            arm, changes = VARIANT_DRIVING[driving]
            return dataclasses.replace(arm_params(arm), **changes, **self.start(s)), \
                {"variant": driving}
        if driving in AA_DRIVING:  # a recorded brain in the other arm
            rec_arm, arm = AA_DRIVING[driving]
            if not payload or "brain" not in payload:
                raise RuntimeError(f"{driving} needs its {rec_arm} trip's recorded brain")
            b = payload["brain"]
            return dataclasses.replace(
                arm_params(arm), profile=f"{b['profile']}:{rec_arm}-seed{s['seed']}",
                profile_t_s=tuple(b["profile_t_s"]), profile_v_mps=tuple(b["profile_v_mps"]),
                **self.start(s)), {"variant": driving}
        if driving in FOLLOWED_DRIVING:  # a trip's trace, followed again
            if not payload or "t_s" not in payload:
                raise RuntimeError(f"{driving} needs its {FOLLOWED_DRIVING[driving]} trip's result")
            label = f"{driving.replace('_', '-')}-seed{s['seed']}"
            return profile_params(payload["t_s"], payload["v_mps"], ambient_c=float(s["ambient_c"]),
                                  heating=s["heating"], seed=int(s["seed"]), label=label,
                                  **self.start(s)), {"followed": FOLLOWED_DRIVING[driving]}
        # a DP optimum of the eco trip (or of the normal one), driven as a profile
        arm = DP_ARM[driving]
        if not payload or "windows_truth" not in payload:
            raise RuntimeError(f"the DP optimum needs its {arm} trip's result and windows")
        info = {}
        if driving == "optimal_unconstrained":  # the plant-best of the DP's candidates
            dp, note, info["candidates"] = unconstrained_benchmark(
                payload, lambda c: self._plant_e_eq(s, c, driving))
        else:
            dp, note = dp_optimum(payload, drivable=True)
        if not dp.feasible or dp.t_s.size < 2:
            raise DpInfeasible(f"no feasible DP trajectory for the {arm} trip ({note})")
        return self._dp_params(s, dp, driving), {"dp": dp, "dp_note": note, **info}

    def _dp_params(self, s: dict, dp, driving: str) -> RunParams:
        """A DP trajectory as the profile trip of the task's settings ``s``."""
        label = f"dp-{driving.replace('_', '-')}-seed{s['seed']}"
        return profile_params(dp.t_s, dp.v_mps, ambient_c=float(s["ambient_c"]),
                              heating=s["heating"], seed=int(s["seed"]), label=label,
                              **self.start(s))

    def _plant_e_eq(self, s: dict, dp, driving: str) -> float:
        """A DP candidate's score: its E_eq (MJ, the end state credited) driven as the task's
        profile trip (the trip the task then runs, if chosen: the same E_eq)."""
        run = run_keyed(self.start_soc(self._dp_params(s, dp, driving)))
        return end_state_credit(run)["e_eq_mj"]

    def payload(self, task, run: TripRun) -> dict | None:
        """A corridor arm's trip gives its trace and the DP's windows (the eco trip's for the
        optima at its time, the normal trip's for the one at the human's)."""
        if task.trip == "corridor" and task.get("driving") in ("eco", "normal"):
            return corridor_trip_payload(run, windows=True)
        return None


TRIPS = ExperimentTrips()
