"""The preview horizons: how far ahead each part of the system plans, sees or shows (s, or steps
of the 1 s planning period). One place for them, with their sources; the users import them.

Bottom layer: imports nothing from the project. The values are those every replay reference was
recorded with (tests/test_replay_regression.py): changing one changes the trips.

The chain, from the plan to the driver:
- the EAD planner plans up to ``PLANNER_HORIZON_S`` ahead (the trip's end on the corridor), at
  least ``PLANNER_MIN_HORIZON_S``; a recorded profile is previewed ``PROFILE_PREVIEW_S`` ahead;
  a fallback holds the speed for ``FALLBACK_PREVIEW_S``;
- the heating MPC uses the first ``MPC_HORIZON_N`` steps of the preview; its heat-banking layer
  (``eco-bank``) the next ``BANK_LOOKAHEAD_S`` for the next long stop;
- the websocket frame carries at most ``FRAME_PREVIEW_MAX_S`` of it;
- the driver's instruction reads the next ``INSTRUCTION_LOOKAHEAD_S``.
"""

from __future__ import annotations

# ---------------------------------------------------------------- what the stack plans
# The EAD planner's reach (planner.ead.EadParams.horizon_s, a tunable with this default): far
# enough for the corridor's trips to reach their end, so the heating MPC sees how long a stop
# beyond its own horizon lasts (EcoHeatingMPC.stop_end_s).
PLANNER_HORIZON_S = 300.0
# Its shortest plan (EadParams.min_horizon_s, a tunable with this default): a plan near the
# trip's end, or the stop of an unknown position, is never shorter; as long as MPC_HORIZON_N.
PLANNER_MIN_HORIZON_S = 30.0
# A recorded profile is known to its end: its preview reaches as far as the EAD planner's does
# (PLANNER_HORIZON_S), so the heating MPC sees how long a stop beyond its own horizon lasts
# (EcoHeatingMPC.stop_end_s) on a profile trip as on the corridor (stack.ProfilePreview;
# docs/eco-heating.md: 96 pairs at parity with 300 s against 93 with the former 40 s).
PROFILE_PREVIEW_S = 300.0
# A fallback preview (the held speed: stack.fallback_preview, the corridor human's own):
# > 30 s so that, between two plans, >= 30 s remain ahead of "now".
FALLBACK_PREVIEW_S = 40.0

# ---------------------------------------------------------------- what the heating MPC uses
# The paper's prediction horizon N_p = 30 steps of its 1 s sampling time
# (heating.mpc.MpcSettings.horizon_n, a tunable with this default).
MPC_HORIZON_N = 30

# The heat-banking MPC's coarse layer (heating.bank, the ``eco-bank`` mode): it looks this far
# ahead in the preview for the next long stop (within the planner's and a profile's reach, so a
# stop 40-90 s ahead, beyond MPC_HORIZON_N, is seen; issue 31), counts a stop as long from
# BANK_MIN_STOP_S (the stops where constant heating idles the engine for heat: >= 20 s, the
# oracle's in docs/eco-heating.md), and pre-heats the cabin during the BANK_LEAD_S before it.
BANK_LOOKAHEAD_S = 180.0
BANK_MIN_STOP_S = 20.0
BANK_LEAD_S = 60.0

# ---------------------------------------------------------------- what the driver sees
# The websocket frame's preview (ecoheat_server.frame): the tablet shows 35 s; a planner's plan
# may reach the trip's end, so the frame cuts it here.
FRAME_PREVIEW_MAX_S = 60.0
# The driver's one instruction (ecoheat_server.advice, its LOOKAHEAD_S) reads the plan's next
# 10 s: a stop shown after its 2 s hold (advice.HOLD_S) still has >= 8 s of the look-ahead left.
INSTRUCTION_LOOKAHEAD_S = 10.0
