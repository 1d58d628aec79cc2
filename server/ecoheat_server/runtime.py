"""The tick loop: one loop for sim / replay / live, differing only in clock and input source.

The loop runs in its own thread (never on the asyncio event loop), so no websocket client can
delay a tick. Per tick: source -> ``AdvisoryStack.step`` -> tick log -> frame callback. The frame
callback must not block (the broadcaster hands the frame to the event loop and returns).

Clocks: ``PacedClock(speedup)`` sleeps to a fixed schedule (real time / speedup), measuring the
wake-up lateness (jitter); ``FreeClock`` never sleeps (headless replay, tests).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ecoheat_core.loop.params import (  # noqa: F401
    LiveSettings,
    RunParams,
    SourceUnavailable,
    params_from_header,
)
from ecoheat_core.loop.run import (  # noqa: F401
    ReplayResult,
    TickLoop,
    make_sim_source,
    make_stack,
    replay_ticklog,
)
from ecoheat_core.loop.scenarios import Scenario, load_scenario
from ecoheat_core.loop.sources import ReplaySource
from ecoheat_core.loop.ticklog import TickLog
from ecoheat_core.rates import TICK_HZ
from ecoheat_core.stack import AdvisoryStack
from ecoheat_server.advice import InstructionFilter
from ecoheat_server.can.source import CanSimSource
from ecoheat_server.frame import build_frame  # the frame, next to its models
from ecoheat_server.sources import LiveSource

FRAME_HZ = 10.0  # websocket frames per wall-clock second, whatever the speedup
JITTER_WINDOW = 600  # ticks kept for the status percentiles (60 s at 10 Hz)


# ---------------------------------------------------------------- clocks
class PacedClock:
    """Ticks on a fixed wall-clock schedule: tick k is due at ``t0 + k * dt / speedup``.
    When the loop falls more than one period behind it re-anchors (skips wall time, never sim
    time) instead of bursting to catch up; such ticks are counted as overruns."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError("speedup must be a positive number")
        self.speedup = speedup
        self._t0: float | None = None
        self._k = 0
        self.overruns = 0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._k = 0

    def wait_next(self, dt_s: float, stop: threading.Event) -> float:
        """Sleep until the next tick is due; return its lateness in s (>= 0)."""
        assert self._t0 is not None
        self._k += 1
        period = dt_s / self.speedup
        due = self._t0 + self._k * period
        now = time.perf_counter()
        if due - now > 0:
            stop.wait(due - now)
        now = time.perf_counter()
        late = now - due
        if late > period:
            self.overruns += 1
            self._t0, self._k = now, 0
        return max(late, 0.0)


class FreeClock:
    """No pacing: as fast as the CPU allows (headless replay)."""

    speedup = math.inf
    overruns = 0

    def start(self) -> None:
        pass

    def wait_next(self, dt_s: float, stop: threading.Event) -> float:
        return 0.0


# ---------------------------------------------------------------- building a run
def make_source(params: RunParams, *, live: LiveSettings | None = None,
                scenario: Scenario | None = None, replay_log: TickLog | None = None,
                v2i_allow=None, v2i_key: str | None = None, v2i_window_s: float | None = None):
    """The input source of ``params.mode``: the loop's simulated car (through the CAN codec on a
    virtual bus with ``can_sim``), a recorded log, or the car over CAN (``live``'s bus and V2I
    feed, with the feed's sender allow-list ``v2i_allow``, HMAC key ``v2i_key`` and freshness
    window ``v2i_window_s``; ``None``: the feed's defaults)."""
    if params.mode == "sim":
        source = make_sim_source(params, scenario or load_scenario(params))
        return CanSimSource(source) if params.can_sim else source
    if params.mode == "replay":
        if replay_log is None:
            raise SourceUnavailable("replay mode needs a tick log (--replay LOG)")
        return ReplaySource(replay_log)
    if params.mode == "live":
        return LiveSource(params, live, v2i_allow=v2i_allow, v2i_key=v2i_key,
                          v2i_window_s=v2i_window_s)
    raise SourceUnavailable(f"unknown mode {params.mode!r} (known: sim, replay, live)")


# ---------------------------------------------------------------- the paced loop
class Runtime(TickLoop):
    """The loop of ``ecoheat_core.loop.run.TickLoop`` with a clock, its own thread and
    websocket frames; ``start()`` spawns the tick thread.

    ``on_frame(frame: dict)`` is called from the tick thread at <= ``FRAME_HZ`` wall-clock rate;
    it must return quickly."""

    def __init__(self, *, params: RunParams, stack: AdvisoryStack, source, clock,
                 log_path: str | Path | None, on_frame: Callable[[dict], None] | None = None,
                 tick_hz: float = TICK_HZ, max_ticks: int | None = None,
                 frame_hz: float = FRAME_HZ, sinks: tuple = (),
                 header_extra: dict | None = None) -> None:
        super().__init__(params=params, stack=stack, source=source, log_path=log_path,
                         tick_hz=tick_hz, max_ticks=max_ticks, sinks=sinks,
                         header_extra=header_extra)
        self.clock = clock
        self.on_frame = on_frame
        if stack.timer is None:  # the server's loop times its planner and MPC by the wall clock
            stack.timer = time.perf_counter  # (into diagnostics only: replay ignores them)
        # frames on tick counts, not on measured wall time (jitter must not drop frames):
        # every n-th tick so that frames stay <= frame_hz at this clock's speedup
        speedup = getattr(clock, "speedup", 1.0)
        ticks_per_frame = tick_hz * speedup / frame_hz if frame_hz > 0 else 1.0
        self._frame_every = max(1, math.ceil(ticks_per_frame - 1e-9)) \
            if math.isfinite(ticks_per_frame) else 1
        self._thread: threading.Thread | None = None
        self.seq = 0
        self.jitter_s: collections.deque[float] = collections.deque(maxlen=JITTER_WINDOW)
        self.step_s: collections.deque[float] = collections.deque(maxlen=JITTER_WINDOW)
        self.tick_wall_s: collections.deque[float] = collections.deque(maxlen=JITTER_WINDOW)
        self.last_solve_s: float | None = None  # duration of the last replanning step
        self.last_timing_s: dict[str, float] = {}  # planner / heating share of it
        self.last_frame: dict | None = None
        self.frame_errors = 0
        self.last_frame_error: str | None = None
        self._t0 = 0.0
        self._tick_unix_s = 0.0

    # -- control
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="ecoheat-tick", daemon=True)
        self.state = "running"
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- the hooks of the loop
    def run(self, collect: bool = False) -> None:
        self.clock.start()
        super().run(collect=collect)

    def _begin_tick(self, k: int) -> None:
        self._tick_unix_s = time.time()
        self._t0 = time.perf_counter()
        self.tick_wall_s.append(self._t0)

    def _end_tick(self, k: int, inp, out, extra: dict) -> None:
        dt = time.perf_counter() - self._t0
        self.step_s.append(dt)
        if out.diagnostics.get("replanned"):
            self.last_solve_s = dt
            self.last_timing_s = out.diagnostics.get("timing_s") or {}
        if self.on_frame is not None and k % self._frame_every == 0:
            self.seq += 1
            if self.seq == 1 or getattr(self, "_instruction_filter", None) is None:
                self._instruction_filter = InstructionFilter()  # one per run, fresh at its start
            try:
                frame = build_frame(seq=self.seq, mode=self.params.mode, inp=inp, out=out,
                                    extra=extra, tick_unix_s=self._tick_unix_s,
                                    instruction_filter=self._instruction_filter)
                self.last_frame = frame
                self.on_frame(frame)
            except Exception as exc:  # a frame bug must not stop the car's tick
                self.frame_errors += 1
                self.last_frame_error = f"{type(exc).__name__}: {exc}"

    def _pace(self) -> None:
        self.jitter_s.append(self.clock.wait_next(self.dt_s, self._stop))

    # -- figures for /api/status
    def stats(self) -> dict:
        def pct(xs, q):
            if not xs:
                return None
            s = sorted(xs)
            return s[min(len(s) - 1, int(math.ceil(q * len(s))) - 1)]

        jit = list(self.jitter_s)
        steps = list(self.step_s)
        walls = list(self.tick_wall_s)
        rate = (len(walls) - 1) / (walls[-1] - walls[0]) if len(walls) > 2 and walls[-1] > walls[0] \
            else None
        ms = lambda x: None if x is None else round(x * 1e3, 3)  # noqa: E731
        return {
            "state": self.state, "error": self.error, "ticks": self.ticks, "t_s": round(self.t_s, 3),
            "seq": self.seq, "overruns": self.clock.overruns,
            "measured_tick_hz": None if rate is None else round(rate, 2),
            "jitter_ms_p50": ms(pct(jit, 0.5)), "jitter_ms_p99": ms(pct(jit, 0.99)),
            "jitter_ms_max": ms(max(jit) if jit else None),
            "step_ms_p99": ms(pct(steps, 0.99)), "last_solve_ms": ms(self.last_solve_s),
            "last_preview_solve_ms": ms(self.last_timing_s.get("preview")),
            "last_heating_solve_ms": ms(self.last_timing_s.get("heating")),
            "frame_errors": self.frame_errors, "last_frame_error": self.last_frame_error,
            "sink_errors": {type(x).__name__: x.error for x in self.sinks if getattr(x, "error", None)},
            "log_path": str(self.log_path) if self.log_path else None,
        }
