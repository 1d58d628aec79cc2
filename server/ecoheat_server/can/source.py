"""``--can-sim``: the simulated car seen through the CAN codec, as a source that wraps another.

The inner source (``SimSource``, ``CorridorSource``) is the car; this wrapper puts the CAN path
between it and the stack, like the real car's bus (``CanSimBridge``: both ends on a private
virtual channel). Per tick:

- the HVAC command the car applies is the one it received over CAN while its watchdog holds
  the override, else the car's own setting (``ConstantHeating``, the baseline);
- the car's signals go out as frames and come back decoded (``valid=False`` when stale);
- after the stack's step its command goes out over CAN.

Everything else (the ground truth, the initial state) is the inner source's.
"""

from __future__ import annotations

import dataclasses

from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.loop.contracts import GroundTruth, Source
from ecoheat_core.types import TickInput, TickOutput

from .bus import CanSimBridge


class CanSimSource(Source):
    def __init__(self, inner: Source, bridge: CanSimBridge | None = None) -> None:
        self.inner = inner
        self.bridge = bridge if bridge is not None else CanSimBridge()
        self._own_hvac = ConstantHeating()  # the car's own HVAC setting, without override
        self._car_state = None  # the car's signals as it last published them (before CAN)

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if last is not None and k > 0:
            ov = self.bridge.car_override(t_s)
            hvac = ov.command if ov.active else self._own_hvac.command(self._car_state)
            last = dataclasses.replace(last, hvac=hvac)
        inp = self.inner.read(k, t_s, last)
        if inp is None:
            return None
        self._car_state = inp.vehicle
        # encoded, sent, decoded (valid if fresh)
        return dataclasses.replace(inp, vehicle=self.bridge.exchange(inp.vehicle).state)

    def apply(self, out: TickOutput, t_s: float) -> None:
        self.inner.apply(out, t_s)
        self.bridge.stack.send_command(out.hvac, t_s, override=out.hvac.valid)

    def close(self, t_s: float) -> None:
        try:
            self.inner.close(t_s)
        finally:
            self.bridge.close()

    def initial_state(self) -> dict | None:
        return self.inner.initial_state()

    def truth(self) -> GroundTruth | None:
        inner = self.inner.truth()
        if inner is None:
            return None
        return dataclasses.replace(inner, extra={**inner.extra, "can": self.bridge.summary()})

    def attach_can_log(self, path) -> bool:
        """Record the stack side of the simulated bus (Rx vehicle frames, Tx HVAC commands),
        like a logger on the car's bus would."""
        if self.bridge.stack.log is None:
            self.bridge.attach_log(path)
        return True
