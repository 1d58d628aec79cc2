"""The loop's two contracts: where a tick's input comes from (``Source``) and where a tick goes
(``Sink``), and the one shape of a simulated car's ground truth (``GroundTruth``).

Per tick ``k`` at time ``t_s`` the loop calls ``source.read(k, t_s, last)`` (``last``: the stack's
previous ``TickOutput``, the advice and HVAC command in force), ``stack.step``, then
``source.apply(out, t_s)``, the trip meter, the tick log and every ``sink.tick``; at the end
``source.close(t_s)`` and ``sink.close(reason)``.

Every source and sink in the project subclasses these protocols, so it declares what it is and
inherits the no-op defaults of the optional hooks; ``tests/test_contracts.py`` runs each one
against the contract once (as python-can's ``BusABC`` is one interface that every bus honours).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from ecoheat_core.types import TickInput, TickOutput


@dataclass(frozen=True)
class GroundTruth:
    """What only a simulation knows, for evaluation (never the stack): the plant's energy
    ledger, its final stored energies and the HVAC commands it rejected; its per-step trace
    (``loop.sources.TRACE_COLUMNS``, when recorded); SUMO's true queues (the corridor)."""

    ledger: dict
    final: dict
    hvac_rejected: int
    trace: dict | None = None
    queues: object | None = None  # traffic.sumo_sim.TruthLog (corridor trips)
    extra: dict = field(default_factory=dict)  # a wrapper's own counts (e.g. the CAN link's)


@runtime_checkable
class Source(Protocol):
    """A tick's input. ``read`` returns ``None`` when the run is over."""

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        ...

    def apply(self, out: TickOutput, t_s: float) -> None:
        """After the stack's step: send the command to the car (simulated or real)."""

    def close(self, t_s: float) -> None:
        """At the end of the run, whatever its end (release the car, stop SUMO)."""

    def initial_state(self) -> dict | None:
        """The car's state at the start (written into the tick log's header), if known."""
        return None

    def truth(self) -> GroundTruth | None:
        """The simulation's ground truth (``None``: a real car or a recorded log)."""
        return None

    def attach_can_log(self, path) -> bool:
        """Record the stack side of the CAN bus to ``path`` (ASC/BLF); ``False``: no bus."""
        return False


@runtime_checkable
class Sink(Protocol):
    """A per-tick consumer (Rerun, a callback). It never raises into the tick: a sink counts
    its own errors."""

    def tick(self, k: int, inp: TickInput, out: TickOutput, extra: dict) -> None:
        ...

    def close(self, reason: str) -> None:
        """At the end of the run (``reason``: finished | stopped | failed)."""
