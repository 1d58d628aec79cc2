from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict, Field

from ecoheat_core.loop.params import RunParams
from ecoheat_server.deps import BroadcasterDep, SessionDep, SettingsDep

router = APIRouter(prefix="/api", tags=["status"])


class RunStats(BaseModel):
    """The current run (``Runtime.stats``); ``state`` alone while no run exists."""

    model_config = ConfigDict(extra="forbid")
    state: str = Field(description="idle | running | finished | stopped | failed")
    error: str | None = Field(None, description="why the run failed")
    ticks: int | None = Field(None, description="ticks run so far")
    t_s: float | None = Field(None, description="trip time of the last tick, s")
    seq: int | None = Field(None, description="websocket frames published")
    overruns: int | None = Field(None, description="ticks later than one period (re-anchored)")
    measured_tick_hz: float | None = Field(None, description="tick rate over the last 60 s")
    jitter_ms_p50: float | None = Field(None, description="tick wake-up lateness, median, ms")
    jitter_ms_p99: float | None = Field(None, description="tick wake-up lateness, p99, ms")
    jitter_ms_max: float | None = Field(None, description="tick wake-up lateness, max, ms")
    step_ms_p99: float | None = Field(None, description="one tick's work (source, stack, sinks), p99, ms")
    last_solve_ms: float | None = Field(None, description="the last replanning tick, ms")
    last_preview_solve_ms: float | None = Field(None, description="the planner's share of it, ms")
    last_heating_solve_ms: float | None = Field(None, description="the heating MPC's share of it, ms")
    frame_errors: int | None = Field(None, description="frames that could not be built")
    last_frame_error: str | None = Field(None, description="the last of those errors")
    sink_errors: dict[str, str] | None = Field(None, description="record (Rerun) errors by sink")
    log_path: str | None = Field(None, description="this run's tick log")


class BroadcastStats(BaseModel):
    """The websocket fan-out."""

    model_config = ConfigDict(extra="forbid")
    clients: int = Field(description="connected tablets")
    frames_published: int = Field(description="frames handed to the broadcaster")
    send_delay_ms_p50: float | None = Field(None, description="publish-to-send delay, median, ms")
    send_delay_ms_p99: float | None = Field(None, description="publish-to-send delay, p99, ms")
    clients_dropped_for_timeout: int = Field(description="tablets dropped: a send timed out")
    frames_skipped: int = Field(description="frames a slow tablet skipped (it gets the latest)")


class V2IStats(BaseModel):
    """Live mode's V2I feed (``UdpV2IFeed.stats``)."""

    model_config = ConfigDict(extra="forbid")
    received: int = Field(description="datagrams received")
    dropped: int = Field(description="datagrams dropped beyond the per-tick caps")
    rejected: dict[str, int] = Field(description="datagrams rejected, by reason (docs/server.md)")
    last_error: str | None = Field(None, description="the last rejection's message")
    allow: list[str] = Field(description="the senders' allow-list (CIDR)")
    authenticated: bool = Field(description="datagrams must carry a valid HMAC")
    window_s: float = Field(description="freshness window of signed datagrams, s")
    senders: int = Field(description="signed senders tracked (newest sequence and time each)")
    rcvbuf_bytes: int = Field(description="the socket's receive buffer as the kernel gives it")
    polls_cut: int = Field(description="polls that reached their time bound before the socket "
                           "was read dry (the rest waited for the next tick)")
    counts_kernel_drops: bool = Field(description="the kernel's drops are counted (reason "
                                      "kernel; Linux)")


class Status(BaseModel):
    """The server, its run and its clients."""

    model_config = ConfigDict(extra="forbid")
    mode: str = Field(description="sim | replay | live")
    tick_hz: float = Field(description="the loop's tick rate, Hz")
    params: RunParams = Field(description="the run's parameters (the trip's key)")
    run: RunStats = Field(description="the current run")
    clients: int = Field(description="connected tablets")
    broadcast: BroadcastStats = Field(description="the websocket fan-out")
    session_control: bool = Field(description="false when the server has no token: "
                                              "POST /api/session is refused")
    v2i: V2IStats | None = Field(None, description="live mode's V2I feed; null without a feed")
    refused: dict[str, int] = Field({}, description="connections and requests refused, by "
                                    "reason: ws_rate (accept-rate limit), ws_full (global cap), ws_per_addr "
                                    "(per-address cap), ws_idle (closed for idleness), ws_control (a ping "
                                    "flood), http_slow (no complete request line and headers in time), "
                                    "http_slow_body (a body not complete in time), http_per_addr (HTTP "
                                    "connections per address), http_rate (the REST API's rate limit), "
                                    "ws_origin, ws_host, http_host, http_origin (docs/server.md)")
    recovered: list[dict[str, Any]] = Field([], description="what the start-up recovery "
                                            "repaired in the newest runs (a crash's cut logs)")


@router.get("/status", response_model=Status)
def get_status(request: Request, session: SessionDep, broadcaster: BroadcasterDep,
               settings: SettingsDep) -> Status:
    """Mode, tick rate, connected tablets, tick jitter and last solve times."""
    s = session.status()
    b = broadcaster.stats()
    feed = getattr(getattr(session.runtime, "source", None), "v2i_feed", None)
    v2i = feed.stats() if feed is not None and hasattr(feed, "stats") else None
    return Status(mode=s["params"]["mode"], tick_hz=s["tick_hz"], params=s["params"],
                  run=s["run"], clients=b["clients"], broadcast=b,
                  session_control=settings.token is not None, v2i=v2i,
                  refused=dict(getattr(request.app.state, "refused", {})),
                  recovered=list(getattr(request.app.state, "recovered", [])))
