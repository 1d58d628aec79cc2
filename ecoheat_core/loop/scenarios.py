"""What a run drives, by name: the scenario registry (CLI choices, the API's enum and the docs'
lists derive from ``SCENARIOS`` and ``DRIVING_MODES``).

- ``default``: the built-in city trip (``profiles.BUILTIN_PROFILES["city"]``), its profile is
  the advice; no signals.
- ``profile``: a target profile carried in the run's parameters (``RunParams.profile_t_s`` /
  ``profile_v_mps``: a file's content, a built-in cycle, a recorded eco-trajectory).
- ``corridor``: the signalized SUMO corridor with its seeded rush-hour traffic in the loop
  (``loop.corridor``); ``eco`` is advised live by the EAD planner from SUMO's V2I frames,
  ``normal`` by a human car-following model (``RunParams.human_model``), in one pipeline with
  the eco arm (``loop.corridor``).
"""

from __future__ import annotations

from dataclasses import dataclass

from ecoheat_core.loop import corridor as cs
from ecoheat_core.loop.params import RunParams, SourceUnavailable
from ecoheat_core.loop.route import Signal, spat_frame  # noqa: F401 - part of this module's API
from ecoheat_core.profiles import BUILTIN_PROFILES, ProfileError, validate
from ecoheat_core.traffic.corridor import build_network, load_corridor

DRIVING_MODES = {
    "eco": "the EAD planner advises (corridor); the profile is the advice (profile scenarios)",
    "normal": "no advice: a human car-following model in SUMO's traffic (corridor); the profile (profile scenarios)",
}


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A time-indexed target profile (``None``: a live planner advises), the signals on the
    route, when the run ends (time and/or distance)."""

    name: str
    profile: tuple | None  # (t_s, v_mps) sequences
    signals: tuple[Signal, ...] = ()
    end_s: float | None = None
    end_position_m: float | None = None
    planner_factory: object = None  # () -> planner with plan(t, x, v, v2i)
    traffic: object = None  # loop.corridor.CorridorTraffic: SUMO in the loop (sim mode)


def _builtin_city(params: RunParams) -> Scenario:
    prof = BUILTIN_PROFILES["city"][0]()
    return Scenario(name="default", profile=(prof.t_s, prof.v_mps), end_s=float(prof.t_s[-1]))


def _carried_profile(params: RunParams) -> Scenario:
    if params.profile_t_s is None or params.profile_v_mps is None:
        raise SourceUnavailable("scenario 'profile' needs the profile (profile_t_s, profile_v_mps)")
    try:
        prof = validate(params.profile_t_s, params.profile_v_mps, source=params.profile or "profile")
    except ProfileError as exc:
        raise SourceUnavailable(str(exc)) from None
    return Scenario(name="profile", profile=(prof.t_s, prof.v_mps), end_s=float(prof.t_s[-1]))


def _corridor(params: RunParams) -> Scenario:
    corr = load_corridor()
    files = build_network(corr)
    traffic = cs.CorridorTraffic(corridor=corr, files=files, seed=params.seed,
                                 depart_s=cs.trip_depart_s(params.seed, corr.params.cycle_s),
                                 penetration=params.penetration)
    signals = tuple(Signal(id=i.id, position_m=float(i.position_m), plan=i.plan)
                    for i in cs.trip_intersections(traffic))  # plans on the trip clock
    # a recorded brain (the A/A check) replaces the arm's own: no planner then
    live_eco = params.driving == "eco" and params.profile_t_s is None
    factory = ((lambda: cs.make_planner(traffic, eco_speed_mps=params.eco_cruise_mps))
               if live_eco else cs.HeldSpeedPlanner)
    return Scenario(name="corridor", profile=None, signals=signals, end_s=cs.MAX_TRIP_S,
                    end_position_m=float(corr.length_m), planner_factory=factory,
                    traffic=traffic)


# name -> (loader, description)
SCENARIOS = {
    "default": (_builtin_city, "the built-in city trip profile (no signals)"),
    "profile": (_carried_profile, "a target profile given with the run (file or built-in cycle)"),
    "corridor": (_corridor, "the signalized SUMO corridor with rush-hour traffic in the loop"),
}
# the scenarios a run names without carrying data (serve's --scenario, the API's scenario);
# "profile" needs the profile itself in the run's parameters (simulate --profile, experiments)
NAMED_SCENARIOS: tuple[str, ...] = tuple(n for n in SCENARIOS if n != "profile")


def load_scenario(params: RunParams) -> Scenario:
    if params.scenario not in SCENARIOS:
        raise SourceUnavailable(f"unknown scenario {params.scenario!r} "
                                f"(known: {', '.join(SCENARIOS)})")
    if params.driving not in DRIVING_MODES:
        raise SourceUnavailable(f"unknown driving {params.driving!r} "
                                f"(known: {', '.join(DRIVING_MODES)})")
    return SCENARIOS[params.scenario][0](params)
