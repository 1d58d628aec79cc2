"""The one closed loop of the product: source -> ``AdvisoryStack.step`` -> sinks, tick by tick.

``simulate``, every experiment, ``replay`` and ``serve`` run this loop; they differ only in the
source (simulated car on a profile, SUMO corridor, recorded log, the real car), the sinks (tick
log, Rerun, websocket frames) and the clock (free-running here; paced by the server). The
contracts: ``loop.contracts``; the rates: ``ecoheat_core.rates``.
"""
