"""The baseline: constant HVAC inputs (the paper's T_sp = 23 C, W_bl = 40 %)."""

from __future__ import annotations

from dataclasses import dataclass

from ecoheat_core.types import HvacCommand, SpeedPreview, VehicleState

BASELINE_TSP_C = 23.0
BASELINE_W_BL_PCT = 40.0


@dataclass
class ConstantHeating:
    tsp_c: float = BASELINE_TSP_C
    w_bl_pct: float = BASELINE_W_BL_PCT
    name: str = "constant"

    def command(self, state: VehicleState, preview: SpeedPreview | None = None) -> HvacCommand:
        return HvacCommand(t_s=state.t_s, tsp_c=self.tsp_c, w_bl_pct=self.w_bl_pct, mode="constant")
