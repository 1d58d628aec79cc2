"""Per-tick sinks of the runtime besides the tick log: the Rerun engineering record.

A sink (``ecoheat_core.loop.contracts.Sink``) has ``tick(k, inp, out, extra)`` and
``close(reason)``; it never raises into the tick (errors are counted and kept in ``error``)."""

from __future__ import annotations

from pathlib import Path

from ecoheat_core.loop.contracts import Sink
from ecoheat_core.types import TickInput, TickOutput


class SinkUnavailable(RuntimeError):
    """A sink could not be opened (the message says why)."""


class RerunSink(Sink):
    """Vehicle signals, advised speed, fallback flag and solve time every tick; the preview at
    every replan (``ecoheat_server.rerun_log.RerunRecorder``, ``sim_time`` = the tick's ``t_s``)."""

    def __init__(self, save_path: str | Path | None = None, connect_addr: str | None = None,
                 app_id: str = "ecoheat") -> None:
        # lazy: rerun-sdk (about 1 s to import): loaded only when a record is asked for
        from ecoheat_server.rerun_log import RerunError, RerunRecorder, vehicle_state_row

        self._row = vehicle_state_row
        try:
            self.recorder = RerunRecorder(save_path, connect_addr, app_id)
        except (RerunError, ValueError) as exc:
            raise SinkUnavailable(str(exc)) from None
        self.errors = 0
        self.error: str | None = None

    def tick(self, k: int, inp: TickInput, out: TickOutput, extra: dict) -> None:
        try:
            row = self._row(inp.vehicle)
            row["v_target_mps"] = out.preview.speed_at(inp.t_s)
            row["fallback"] = not out.hvac.valid
            timing = out.diagnostics.get("timing_s") if isinstance(out.diagnostics, dict) else None
            if timing and "heating" in timing:
                row["solve_ms"] = 1e3 * timing["heating"]
            heat = out.diagnostics.get("heating") if isinstance(out.diagnostics, dict) else None
            if heat:
                for key in ("beta", "p_dahp_targ_w", "p_dahp_pred_w"):
                    if isinstance(heat.get(key), (int, float)):
                        row[key] = heat[key]
            if out.diagnostics.get("replanned"):
                row["strategy"] = out.preview.strategy
            self.recorder.log_row(inp.t_s, row)
            if out.diagnostics.get("replanned"):
                self.recorder.log_preview(inp.t_s, out.preview)
        except Exception as exc:  # the record must never stop the car's tick
            self.errors += 1
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self, reason: str = "") -> None:
        try:
            self.recorder.close()
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"
        if self.recorder.sink_error:
            self.error = self.recorder.sink_error
