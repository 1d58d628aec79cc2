"""The server's one session: owns the current ``Runtime`` and starts/stops/resets it.

``Session(isolate=True)`` (what ``ecoheat serve`` uses, ``Settings.loop_process``) runs the loop
in a process of its own (``LoopWorker``): no work of the web process (handshakes, fan-out,
requests) can take the tick's GIL. The worker holds an in-process ``Session`` and answers the
parent's start / stop / status over a pipe; frames come back as serialised payloads on the same
pipe, sent by a writer thread from a latest-frame slot, so the tick never waits on the pipe
(a web process that stops reading skips frames, counted in ``frames_skipped_pipe``)."""

from __future__ import annotations

import dataclasses
import gc
import itertools
import logging
import multiprocessing as mp
import queue
import signal
import sys
import threading
import time
from pathlib import Path

from ecoheat_core.heating.comfort import ComfortMeter
from ecoheat_core.loop.ticklog import TickLog, sidecar
from ecoheat_server.broadcast import Broadcaster, encode_frame
from ecoheat_server.runtime import (
    TICK_HZ,
    PacedClock,
    Runtime,
    make_source,
    make_stack,
    params_from_header,
)
from ecoheat_server.sinks import RerunSink, SinkUnavailable
from ecoheat_server.sources import LiveSettings, RunParams, SourceUnavailable

log = logging.getLogger("ecoheat_server.session")
WORKER_START_TIMEOUT_S = 120.0  # spawn + imports + the first run's build (SUMO starts at tick 1)
WORKER_CALL_TIMEOUT_S = 60.0  # a start may build a corridor
WORKER_STATUS_TIMEOUT_S = 2.0


class SessionError(RuntimeError):
    """A session change that cannot be done now (HTTP 409) or not at all here (the message says)."""


def default_log_path(runs_dir: Path, mode: str) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    return Path(runs_dir) / f"{stamp}-{mode}-{time.time_ns() % 1_000_000:06d}.jsonl.gz"


class Session:
    def __init__(self, *, params: RunParams, broadcaster: Broadcaster, runs_dir: Path,
                 live: LiveSettings | None = None, replay_log: TickLog | None = None, log_path: Path | None = None,
                 rerun: bool = False, rerun_connect: str | None = None,
                 rerun_save: Path | None = None, v2i_allow=None, v2i_key: str | None = None,
                 v2i_window_s: float | None = None, isolate: bool = False) -> None:
        """``rerun``: write an .rrd next to each run's tick log (the first run's at
        ``rerun_save`` when given); ``rerun_connect``: stream to a Viewer at ``host:port``.
        ``v2i_allow`` / ``v2i_key``: the live V2I feed's sender allow-list (CIDRs) and HMAC key
        (``None``: the feed's own defaults, ``ECOHEAT_V2I_ALLOW`` / ``ECOHEAT_V2I_KEY``) and its
        freshness window ``v2i_window_s`` (``None``: 2 s).
        ``live``: the pacing and live mode's bus and feed (default ``LiveSettings()``).
        ``isolate``: run the loop in a process of its own (module doc)."""
        self.params = params
        self.live = live if live is not None else LiveSettings()
        self.broadcaster = broadcaster
        self.runs_dir = Path(runs_dir)
        self.replay_log = replay_log
        self._first_log_path = log_path
        self.rerun = rerun
        self.rerun_connect = rerun_connect
        self._first_rrd_path = rerun_save
        self.v2i_allow = tuple(v2i_allow) if v2i_allow is not None else None
        self.v2i_key = v2i_key
        self.v2i_window_s = v2i_window_s
        self.isolate = isolate
        self.runtime: Runtime | RemoteRun | None = None
        self._worker: LoopWorker | None = None
        self._lock = threading.Lock()

    def _worker_kwargs(self) -> dict:
        return dict(params=self.params, live=self.live, runs_dir=self.runs_dir, replay_log=self.replay_log,
                    log_path=self._first_log_path, rerun=self.rerun,
                    rerun_connect=self.rerun_connect, rerun_save=self._first_rrd_path,
                    v2i_allow=self.v2i_allow, v2i_key=self.v2i_key,
                    v2i_window_s=self.v2i_window_s)

    def _live_worker(self) -> "LoopWorker":
        w = self._worker
        if w is None or not w.alive:
            if w is not None:
                w.close()
            w = self._worker = LoopWorker(self._worker_kwargs(), self.broadcaster.publish_payload)
            self._first_log_path = self._first_rrd_path = None  # the worker's session has them
        return w

    def _changed(self, changes: dict | None) -> tuple[RunParams, LiveSettings]:
        """The run parameters and live settings with ``changes`` (names of either) applied."""
        changes = changes or {}
        live = {k: v for k, v in changes.items() if k in LiveSettings.__pydantic_fields__}
        run = {k: v for k, v in changes.items() if k not in live}
        return (dataclasses.replace(self.params, **run) if run else self.params,
                dataclasses.replace(self.live, **live) if live else self.live)

    def _build(self, params: RunParams, live: LiveSettings) -> Runtime:
        if params.mode == "replay":
            if self.replay_log is None:
                raise SourceUnavailable("replay mode needs a tick log (--replay LOG)")
            recorded = params_from_header(self.replay_log.header)
            stack, _ = make_stack(recorded)
            run_params = recorded
        else:
            stack, scenario = make_stack(params)
            run_params = params
        source = make_source(run_params, live=live, replay_log=self.replay_log,
                             scenario=scenario if params.mode == "sim" else None,
                             v2i_allow=self.v2i_allow, v2i_key=self.v2i_key,
                             v2i_window_s=self.v2i_window_s)
        log_path = Path(self._first_log_path or default_log_path(self.runs_dir, params.mode))
        try:  # over CAN (sim through the codec, live): the drive's bus log beside its tick log
            log_path.parent.mkdir(parents=True, exist_ok=True)
            source.attach_can_log(sidecar(log_path, ".blf"))
        except (OSError, ValueError) as exc:
            source.close(0.0)
            raise SourceUnavailable(f"CAN log: {exc}") from None
        sinks = []
        if self.rerun or self.rerun_connect:
            try:
                rrd = Path(self._first_rrd_path or sidecar(log_path, ".rrd"))
                sinks.append(RerunSink(rrd if self.rerun else None, self.rerun_connect))
            except SinkUnavailable as exc:
                source.close(0.0)
                raise SourceUnavailable(f"Rerun: {exc}") from None
        self._first_log_path = None
        self._first_rrd_path = None
        return Runtime(params=run_params, stack=stack, source=source,
                       clock=PacedClock(live.speedup), log_path=log_path,
                       on_frame=self.broadcaster.publish, tick_hz=TICK_HZ, sinks=tuple(sinks),
                       # how the session ran the trip (not its key: replay ignores it), so that
                       # a live log says which bus and V2I feed it came from
                       header_extra={"live": dataclasses.asdict(live)})

    def start(self, **changes) -> dict:
        if self.isolate:
            return self._remote("start", changes)
        with self._lock:
            if self.runtime is not None and self.runtime.alive:
                raise SessionError("a run is in progress: stop or reset it first")
            params, live = self._changed(changes)
            runtime = self._build(params, live)  # raises SourceUnavailable before anything changes
            self.params, self.live, self.runtime = params, live, runtime
            runtime.start()
            return self.status()

    def stop(self) -> dict:
        if self.isolate:
            return self._remote("stop", None) if self._worker is not None else self.status()
        with self._lock:
            if self.runtime is not None:
                self.runtime.stop()
            return self.status()

    def reset(self, **changes) -> dict:
        self.stop()
        return self.start(**changes)

    def close(self) -> None:
        """Stop the run and end the loop's process (server shutdown)."""
        self.stop()
        w = self._worker
        if w is not None:
            w.close()

    def _remote(self, op: str, changes: dict | None) -> dict:
        with self._lock:
            w = self._live_worker()
            try:
                st = w.call(op, changes)
            except LoopWorkerError as exc:
                raise SessionError(str(exc)) from None
            if op == "start":
                self.params, self.live = self._changed(changes)
                self.runtime = RemoteRun(w)
            return _public(st)

    def status(self) -> dict:
        if self.isolate:
            w = self._worker
            if w is not None:
                return _public(w.status())
            return {"params": dataclasses.asdict(self.params),
                    "live": dataclasses.asdict(self.live), "tick_hz": TICK_HZ,
                    "run": {"state": "idle"}}
        rt = self.runtime
        return {
            "params": dataclasses.asdict(self.params),
            "live": dataclasses.asdict(self.live),
            "tick_hz": TICK_HZ,
            "run": rt.stats() if rt is not None else {"state": "idle"},
        }


# ---------------------------------------------------------------- the loop in its own process
def _public(st: dict) -> dict:
    """A session status as ``Session.status`` gives it (the worker's extras left out)."""
    return {k: st[k] for k in ("params", "live", "tick_hz", "run") if k in st}


class LoopWorkerError(RuntimeError):
    """The loop's process did not answer or died (the message says which)."""


class RemoteRun:
    """``Session.runtime`` of an isolated session: the run in the loop's process, seen through
    its status (what ``/api/status`` and ``serve`` read of a ``Runtime``)."""

    def __init__(self, worker: "LoopWorker") -> None:
        self._w = worker
        self.source = _RemoteSource(worker)

    def stats(self) -> dict:
        return self._w.status()["run"]

    @property
    def _run(self) -> dict:
        return (self._w.last_status or {}).get("run") or {}

    @property
    def ticks(self) -> int:
        return int(self.stats().get("ticks") or 0)

    @property
    def state(self) -> str:
        return self.stats().get("state", "idle")

    @property
    def error(self) -> str | None:
        return self.stats().get("error")

    @property
    def alive(self) -> bool:
        return self._w.alive and self.state == "running"

    @property
    def log_path(self) -> Path | None:
        p = self._run.get("log_path")
        return Path(p) if p else None


class _RemoteSource:
    def __init__(self, worker: "LoopWorker") -> None:
        self._w = worker

    @property
    def v2i_feed(self):
        v2i = (self._w.last_status or {}).get("v2i")
        return _Snapshot(v2i) if v2i is not None else None


class _Snapshot:
    def __init__(self, data: dict) -> None:
        self._data = data

    def stats(self) -> dict:
        return dict(self._data)


class LoopWorker:
    """Parent side of the loop's process: requests (start / stop / status) one at a time with an
    id; a reader thread hands frames to ``publish_payload`` and replies to the caller."""

    def __init__(self, session_kwargs: dict, publish_payload) -> None:
        ctx = mp.get_context("spawn")  # a clean process: no threads or locks of this one
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=loop_worker_main, args=(child, session_kwargs),
                                name="ecoheat-loop", daemon=True)
        self.proc.start()
        child.close()
        self.publish_payload = publish_payload
        self.last_status: dict | None = None
        self.frames = 0
        self._ids = itertools.count(1)
        self._call_lock = threading.Lock()
        self._replies: queue.Queue = queue.Queue()
        self._dead = threading.Event()
        self._reader = threading.Thread(target=self._read, name="ecoheat-loop-reader",
                                        daemon=True)
        self._reader.start()
        self._ready = False

    @property
    def alive(self) -> bool:
        return not self._dead.is_set() and self.proc.is_alive()

    def _read(self) -> None:
        while True:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:  # a message that does not unpickle: report, carry on
                log.warning("loop process: unreadable message: %s", exc)
                continue
            if msg[0] == "frame":
                self.frames += 1
                try:
                    self.publish_payload(msg[1])
                except Exception as exc:  # never lose the reader
                    log.warning("publishing a frame failed: %s", exc)
            else:
                self._replies.put(msg)
        self._dead.set()
        self._replies.put(("dead", 0, None))

    def _died(self) -> dict:
        self.proc.join(1.0)
        code = self.proc.exitcode
        last = dict(self.last_status or {"params": {}, "live": {}, "tick_hz": TICK_HZ, "run": {}})
        run = dict(last.get("run") or {})
        if run.get("state") in (None, "idle", "running"):
            run["state"] = "failed"
            run["error"] = run.get("error") or f"the tick loop's process died (exit code {code})"
        last["run"] = run
        self.last_status = last
        return last

    def call(self, op: str, arg=None, timeout_s: float | None = None) -> dict:
        if timeout_s is None:
            timeout_s = WORKER_CALL_TIMEOUT_S if self._ready else WORKER_START_TIMEOUT_S
        with self._call_lock:
            if self._dead.is_set():
                raise LoopWorkerError(f"the tick loop's process is gone "
                                      f"(exit code {self.proc.exitcode})")
            rid = next(self._ids)
            try:
                self.conn.send((op, rid, arg))
            except (OSError, ValueError) as exc:
                raise LoopWorkerError(f"the tick loop's process is gone ({exc})") from None
            deadline = time.monotonic() + timeout_s
            while True:
                left = deadline - time.monotonic()
                try:
                    kind, got, payload = self._replies.get(timeout=max(left, 0.0))
                except queue.Empty:
                    raise LoopWorkerError(f"the tick loop's process did not answer {op!r} "
                                          f"within {timeout_s:g} s") from None
                if kind == "dead":
                    self._died()
                    raise LoopWorkerError(f"the tick loop's process died (exit code "
                                          f"{self.proc.exitcode})")
                if got != rid:
                    continue  # the late answer of a request that timed out
                self._ready = True
                if kind == "error":
                    cls, message, status = payload
                    if status is not None:
                        self.last_status = status
                    if cls == "SourceUnavailable":
                        raise SourceUnavailable(message)
                    raise SessionError(message)
                self.last_status = payload
                return payload

    def status(self) -> dict:
        if self.alive:
            try:
                return self.call("status", None, WORKER_STATUS_TIMEOUT_S if self._ready
                                 else WORKER_START_TIMEOUT_S)
            except LoopWorkerError:
                pass
        if not self.alive:
            return self._died()
        return self.last_status or {"params": {}, "live": {}, "tick_hz": TICK_HZ,
                                    "run": {"state": "idle"}}

    def close(self, timeout_s: float = 10.0) -> None:
        if self.alive:
            try:
                self.call("exit", None, timeout_s)
            except (LoopWorkerError, SessionError, SourceUnavailable):
                pass
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        try:
            self.conn.close()
        except OSError:
            pass


class _PipePublisher:
    """The child's broadcaster: a latest-frame slot and a writer thread that sends it up the
    pipe; ``publish`` (on the tick thread) serialises the frame and returns at once."""

    def __init__(self, send) -> None:
        self._send = send
        self._cond = threading.Condition()
        self._latest: str | None = None
        self._closed = False
        self.skipped = 0
        threading.Thread(target=self._write, name="ecoheat-frame-writer", daemon=True).start()

    def publish(self, frame: dict) -> None:
        payload = encode_frame(frame)
        with self._cond:
            if self._latest is not None:
                self.skipped += 1
            self._latest = payload
            self._cond.notify()

    def publish_payload(self, payload: str) -> None:  # pragma: no cover - parent side only
        raise NotImplementedError

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()

    def _write(self) -> None:
        while True:
            with self._cond:
                while self._latest is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                payload, self._latest = self._latest, None
            try:
                self._send(("frame", payload))
            except (OSError, ValueError):
                return  # the parent is gone


def _warm_up() -> None:
    """What a run's first ticks would otherwise load in a thread beside the tick (competing for
    its GIL): pythermalcomfort (the tablet's comfort figure), compiled once here."""
    try:
        ComfortMeter(background=False)
    except Exception as exc:  # the frame reports the comfort status; never fatal
        log.warning("comfort backend: %s", exc)


def loop_worker_main(conn, session_kwargs: dict) -> None:
    """The loop's process: an in-process ``Session`` driven over ``conn``. Ctrl-C is the
    parent's to handle (it stops the run); a parent that dies (the pipe closes) stops the run,
    which closes its records."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    send_lock = threading.Lock()

    def send(msg) -> None:
        with send_lock:
            conn.send(msg)

    publisher = _PipePublisher(send)
    sess = Session(broadcaster=publisher, isolate=False, **session_kwargs)  # type: ignore[arg-type]
    _warm_up()

    gc.freeze()  # imports and warm-up: out of the collector's way (a full collection is a tick pause)

    def status() -> dict:
        st = sess.status()
        st["run"] = {**st["run"]} if isinstance(st.get("run"), dict) else st.get("run")
        feed = getattr(getattr(sess.runtime, "source", None), "v2i_feed", None)
        st["v2i"] = feed.stats() if feed is not None and hasattr(feed, "stats") else None
        st["frames_skipped_pipe"] = publisher.skipped
        return st

    while True:
        try:
            op, rid, arg = conn.recv()
        except (EOFError, OSError):
            op, rid, arg = "exit", None, None
        try:
            if op == "start":
                sess.start(**(arg or {}))
            elif op == "stop":
                sess.stop()
            elif op == "exit":
                sess.stop()
            reply = ("ok", rid, status())
        except (SessionError, SourceUnavailable) as exc:
            reply = ("error", rid, (type(exc).__name__, str(exc), status()))
        except Exception as exc:  # a bug: say so, keep serving
            reply = ("error", rid, ("SessionError", f"{type(exc).__name__}: {exc}", None))
        if rid is not None:
            try:
                send(reply)
            except (OSError, ValueError):
                op = "exit"
        if op == "exit":
            publisher.close()
            break
    try:
        conn.close()
    except OSError:
        pass
    sys.exit(0)
