#!/usr/bin/env python3
"""The EAD planner's known losses per seed (issue 30, items 3 and 4), from the tick logs of an
eco-driving run (``eco_driving.run(..., out_dir=DIR)`` or ``ecoheat experiment eco-driving --out
DIR``): what the car received, what the planner advised and what the car did, tick by tick.

Per trip (the eco arm; the normal arm's figures beside it where they apply):

- ``i4_delay_s``: the I3-I4 link's time over driving it at the progression speed (15.6 m/s);
  ``i4_cycle_waits``: 1 if that is more than I4's red + 10 s (a green missed on the approach,
  standing in the queue or crawling to the next one);
- ``stops`` (0.5 / 3 m/s hysteresis, as ``loop.corridor.count_stops``), ``stops_green``: those
  where the next signal was green when the car came to rest (only cars ahead stop a car at a
  green: a queue discharging or a platoon that joined it), ``stops_unplanned``: those the advice
  in force 10 s before did not plan (its next-signal strategy was not ``stop``);
- ``standing_speed_up_s``: after the first launch, seconds the car stood (< 1 m/s) more than
  8 m short of the next stop line while the instruction built from the advice (``ecoheat_server.advice.plan_instruction``,
  what the screen says today) was "speed up"; ``standing_go_s``: of those, the seconds where the
  advice asked for more than 1 m/s within 2 s (the plan's own move-off, before the screen's
  10 s look-ahead); ``standing_speed_up_unflagged_s``: of those, the seconds the planner did not
  flag as a queue wait (what a screen that says "queue ahead: wait" on the flag would still
  show as "speed up"); ``queue_wait_s``: the seconds standing there with the flag set;
- ``over_advice_s``: seconds the car was more than 1 m/s faster than the advice in force
  (overshooting it), ``over_advice_speed_up_s``: of those, while the advice was "speed_up".

    python scripts/planner_losses.py DIR [--json]
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "server"))

I3, I4 = "I3", "I4"
PROGRESSION_MPS = 15.6  # the corridor's green band
STANDING_MPS = 1.0
BEHIND_M = 8.0
SLOW_MPS = 5.0


def _ticks(path: Path):
    with gzip.open(path, "rt") as f:
        for line in f:
            rec = json.loads(line)
            if rec.get("kind") == "tick":
                yield rec


def _plans(spat: list) -> dict:
    from ecoheat_core.types import SignalPlan

    return {s["intersection_id"]: (s["position_m"], SignalPlan(**s["plan"])) for s in spat
            if s.get("plan")}


def trip_losses(path: Path) -> dict:
    from ecoheat_core.types import SpeedPreview
    from ecoheat_server.advice import plan_instruction

    plans: dict = {}
    rows = []  # (t, x, v, preview dict)
    for rec in _ticks(path):
        inp, out = rec["input"], rec["output"]
        if not plans and inp.get("v2i") and inp["v2i"].get("spat"):
            plans = _plans(inp["v2i"]["spat"])
        veh = inp["vehicle"]
        rows.append((inp["t_s"], veh["position_m"], veh["speed_mps"], out["preview"]))
    order = sorted(plans.items(), key=lambda kv: kv[1][0])

    def next_signal(x):
        for iid, (pos, plan) in order:
            if pos > x + 0.5:
                return iid, pos, plan
        return None, None, None

    res = {"stops": 0, "stops_green": 0, "stops_unplanned": 0, "slowdowns_unplanned": 0,
           "standing_speed_up_s": 0.0, "standing_speed_up_unflagged_s": 0.0,
           "standing_go_s": 0.0, "queue_wait_s": 0.0, "over_advice_s": 0.0,
           "over_advice_speed_up_s": 0.0, "i4_cycle_waits": 0, "i4_delay_s": float("nan"),
           "trip_s": rows[-1][0]}
    armed = False
    slow_armed = False
    launched = False
    pv_cache: dict = {}
    hist = []  # (t, next-signal strategy) of the advice in force
    dt = rows[1][0] - rows[0][0] if len(rows) > 1 else 0.1
    for t, x, v, pd in rows:
        key = (pd["t0_s"], len(pd["v_mps"]), pd["v_mps"][0], pd["v_mps"][-1])
        pv = pv_cache.get(key)
        if pv is None:
            pv = pv_cache[key] = SpeedPreview(t0_s=pd["t0_s"], dt_s=pd["dt_s"],
                                              v_mps=tuple(pd["v_mps"]),
                                              strategy=pd.get("strategy", "none"))
        iid, pos, plan = next_signal(x)
        ints = pd.get("intersections") or []
        nxt = next((i["strategy"] for i in ints if i["intersection_id"] == iid), None)
        hist.append((t, nxt))
        if armed and v < 0.5:
            res["stops"] += 1
            armed = False
            if plan is not None and plan.state_at(t)[0] == "green":
                res["stops_green"] += 1
            before = [s for (tt, s) in hist if t - 10.5 <= tt <= t - 9.5]
            if before and before[0] != "stop":
                res["stops_unplanned"] += 1
        elif v > 3.0:
            armed = launched = True
        if slow_armed and v < SLOW_MPS:
            slow_armed = False
            before = [s for (tt, s) in hist if t - 10.5 <= tt <= t - 9.5]
            if before and before[0] not in ("stop", None):
                res["slowdowns_unplanned"] += 1
        elif v > 8.0:
            slow_armed = True
        if launched and v < STANDING_MPS and pos is not None and pos - x > BEHIND_M:
            pts = [(pv.t0_s + k * pv.dt_s, s) for k, s in enumerate(pv.v_mps)
                   if pv.t0_s + k * pv.dt_s >= t - pv.dt_s]
            ins = plan_instruction(t, v, pts, valid=pd.get("valid", True))
            if ins.kind == "speed_up":
                res["standing_speed_up_s"] += dt
                if not pd.get("queue_wait"):
                    res["standing_speed_up_unflagged_s"] += dt
                if max(pv.speed_at(t + 0.5 * k) for k in range(5)) > 1.0:
                    res["standing_go_s"] += dt
            if pd.get("queue_wait"):
                res["queue_wait_s"] += dt
        adv = pv.speed_at(t)
        if v > adv + 1.0:
            res["over_advice_s"] += dt
            if pd.get("strategy") == "speed_up":
                res["over_advice_speed_up_s"] += dt
    if I4 in plans and I3 in plans:
        # the I3-I4 link's delay over driving it at the progression speed: more than I4's red
        # (plus the start-up) is a green missed on the approach, standing or crawling
        t3, t4 = _t_at(rows, plans[I3][0]), _t_at(rows, plans[I4][0])
        if t3 is not None and t4 is not None:
            delay = t4 - t3 - (plans[I4][0] - plans[I3][0]) / PROGRESSION_MPS
            res["i4_delay_s"] = round(delay, 1)
            res["i4_cycle_waits"] = int(delay > plans[I4][1].red_s + 10.0)
    for k in ("standing_speed_up_s", "standing_speed_up_unflagged_s", "standing_go_s",
              "queue_wait_s", "over_advice_s", "over_advice_speed_up_s"):
        res[k] = round(res[k], 1)
    return res


def _t_at(rows, x):
    """When the car first reaches ``x`` (None: never)."""
    for r in rows:
        if r[1] >= x:
            return r[0]
    return None


def run(out_dir: Path) -> dict:
    per = {}
    for p in sorted((out_dir / "ticks").glob("*.jsonl.gz")):
        with gzip.open(p, "rt") as f:
            hp = json.loads(f.readline()).get("params", {})
        if hp.get("scenario") != "corridor" or hp.get("driving") not in ("eco", "normal") \
                or hp.get("profile_t_s") is not None:
            continue
        per.setdefault(int(hp["seed"]), {})[hp["driving"]] = trip_losses(p)
    return per


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    per = run(a.out_dir)
    if a.json:
        print(json.dumps(per, indent=1))
        return 0
    cols = ("trip_s", "stops", "stops_green", "stops_unplanned", "slowdowns_unplanned",
            "i4_cycle_waits", "i4_delay_s",
            "standing_speed_up_s", "standing_speed_up_unflagged_s", "standing_go_s",
            "queue_wait_s", "over_advice_s",
            "over_advice_speed_up_s")
    print("seed arm    " + " ".join(f"{c[:14]:>14}" for c in cols))
    tot: dict = {}
    for sd in sorted(per):
        for arm in ("normal", "eco"):
            r = per[sd].get(arm)
            if r is None:
                continue
            print(f"{sd:4d} {arm:6s} " + " ".join(f"{r[c]:14.1f}" for c in cols))
            for c in cols:
                tot.setdefault(arm, {}).setdefault(c, []).append(r[c])
    for arm, d in tot.items():
        print(f"mean {arm:6s} " + " ".join(f"{sum(v) / len(v):14.2f}" for v in d.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
