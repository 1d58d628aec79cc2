"""Heating strategies by name: the one vocabulary of heating modes.

``STRATEGIES`` is the single source. Everything else derives from it: the CLI's ``--heating``
choices, the API's ``heating`` enum, what an ``HvacCommand.mode`` (``types.HeatingMode``) may be
(checked strictly when a tick log is read), the experiments' modes, and the value table of the CAN
signal ``EH_HvacCommand.HeatingMode`` (``ecoheat.dbc``'s ``VAL_`` line must list exactly these
codes; ``can.dbc.load_dbc`` refuses a DBC that does not).

Adding a strategy: its controller (a ``command(state, preview) -> HvacCommand`` object whose
commands carry ``mode=<name>``), one ``HeatingStrategy`` entry here with a new, never reused
``can_code``, and the matching pair on the ``VAL_ 960 HeatingMode`` line of ``ecoheat.dbc``
(the signal holds codes 0..7). The docs' lists are checked against this table by
``tests/test_registries.py``.

``make_heating`` is the one place a controller is built from a run's settings (a mode, a beta
table other than the calibrated file's, constant heating at other settings).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ecoheat_core.heating.beta import BetaTable
from ecoheat_core.heating.constant import (
    BASELINE_TSP_C,
    BASELINE_W_BL_PCT,
    ConstantHeating,
)


@dataclass(frozen=True, kw_only=True, slots=True)
class HeatingStrategy:
    """One heating mode. ``factory(beta)`` builds a fresh controller (``beta``: a ``BetaTable``
    other than the calibrated file's, or None); ``selectable=False`` marks a mode a command can
    carry but a user cannot choose (it has no factory)."""

    name: str
    can_code: int  # raw value of EH_HvacCommand.HeatingMode (the DBC's VAL_ table)
    description: str
    factory: Callable[..., object] | None = None
    selectable: bool = True


def _constant(beta=None):
    return ConstantHeating()


def _mpc(mode: str) -> Callable[..., object]:
    def factory(beta=None):
        # lazy: the MPC loads OSQP and SciPy (about 0.8 s); the CLI, the codec, the API and the
        # tick log read the modes' names without it (heating.bank holds both MPC classes)
        from ecoheat_core.heating import bank

        if mode == "bank":
            return bank.BankingMPC(beta=beta)
        return bank.EcoHeatingMPC(mode=mode, beta=beta)

    return factory


STRATEGIES: dict[str, HeatingStrategy] = {s.name: s for s in (
    HeatingStrategy(name="constant", can_code=0, factory=_constant,
                    description="the baseline, setpoint 23 C and blower 40 % held (the paper's reference)"),
    HeatingStrategy(name="eco", can_code=1, factory=_mpc("paper"),
                    description="the paper's eco-heating MPC (heat demand weighted by beta(v) over a 30 s preview)"),
    HeatingStrategy(name="eco-predictive", can_code=2, factory=_mpc("predictive"),
                    description="the MPC with predicted coolant and cabin temperatures (beyond the paper)"),
    HeatingStrategy(name="eco-bank", can_code=4, factory=_mpc("bank"),
                    description="the predictive MPC banking heat before the planner's next long stop "
                                "and holding the heat request there (issue 31)"),
    HeatingStrategy(name="fallback", can_code=3, selectable=False,
                    description="the baseline command a controller degrades to on a fault (valid=false, "
                                "with a reason); not selectable"),
)}


def _check(strategies: dict[str, HeatingStrategy]) -> None:
    codes = [s.can_code for s in strategies.values()]
    if len(set(codes)) != len(codes):
        raise ValueError(f"heating strategies: duplicate CAN codes {codes}")
    for name, s in strategies.items():
        if name != s.name or not isinstance(s.can_code, int) or s.can_code < 0:
            raise ValueError(f"heating strategy {name!r}: bad entry {s!r}")
        if s.selectable != (s.factory is not None):
            raise ValueError(f"heating strategy {name!r}: selectable modes (only) have a factory")


_check(STRATEGIES)

# every mode an HvacCommand can carry (types.HeatingMode), in registry order
ALL_HEATING_MODES: tuple[str, ...] = tuple(STRATEGIES)
# the modes a user can choose (the CLI's --heating, the API's heating, RunParams.heating)
HEATING_MODES: tuple[str, ...] = tuple(n for n, s in STRATEGIES.items() if s.selectable)


def make_heating(name: str, *, beta=None, tsp_c: float | None = None,
                 w_bl_pct: float | None = None):
    """A fresh controller for ``name``. ``beta``: a ``BetaTable`` other than the calibrated
    file's, or its ``(v_mph, beta)`` pair. ``tsp_c`` / ``w_bl_pct``: constant heating at
    another setpoint / blower setting than the baseline's (the EPA tests' HVAC off, the cold
    test's heater; the baseline's for the one not given). Raises ValueError for an unknown or
    unavailable mode, a bad table, or settings for a mode other than ``constant``."""
    s = STRATEGIES.get(name)
    if s is None or not s.selectable:
        raise ValueError(f"unknown heating mode {name!r} (choose from {', '.join(HEATING_MODES)})")
    if isinstance(beta, tuple):
        try:
            beta = BetaTable(v_mph=tuple(beta[0] or ()), beta=tuple(beta[1]))
        except ValueError as exc:
            raise ValueError(f"heating_beta: {exc}") from None
    if tsp_c is None and w_bl_pct is None:
        return s.factory(beta=beta)
    if name != "constant":
        raise ValueError(f"constant_tsp_c / constant_w_bl_pct apply to heating 'constant', "
                         f"not {name!r}")
    return ConstantHeating(tsp_c=float(BASELINE_TSP_C if tsp_c is None else tsp_c),
                           w_bl_pct=float(BASELINE_W_BL_PCT if w_bl_pct is None else w_bl_pct))
