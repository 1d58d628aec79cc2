from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict

from ecoheat_server.deps import BroadcasterDep, SessionDep, SettingsDep

router = APIRouter(prefix="/api", tags=["status"])


class Status(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: str
    tick_hz: float
    params: dict[str, Any]
    run: dict[str, Any]  # state, ticks, t_s, jitter and solve times (ms), log path
    clients: int
    broadcast: dict[str, Any]
    session_control: bool  # false when the server has no token: POST /api/session is refused


@router.get("/status", response_model=Status)
def get_status(session: SessionDep, broadcaster: BroadcasterDep, settings: SettingsDep) -> Status:
    """Mode, tick rate, connected tablets, tick jitter and last solve times."""
    s = session.status()
    b = broadcaster.stats()
    return Status(mode=s["params"]["mode"], tick_hz=s["tick_hz"], params=s["params"],
                  run=s["run"], clients=b["clients"], broadcast=b,
                  session_control=settings.token is not None)
