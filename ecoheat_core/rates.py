"""The loop's rates, below every package that schedules on them."""

TICK_HZ = 10.0  # plant, sensor and frame rate
TICK_S = 1.0 / TICK_HZ
PLAN_PERIOD_S = 1.0  # planner and MPC rate: the paper's dt
