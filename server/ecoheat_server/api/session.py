from __future__ import annotations

import math
from typing import Literal

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ecoheat_core.heating.registry import HEATING_MODES, STRATEGIES
from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.scenarios import DRIVING_MODES, NAMED_SCENARIOS, SCENARIOS
from ecoheat_core.vehicle.plant import SOAK_MAX_MIN
from ecoheat_server.api.status import RunStats
from ecoheat_server.deps import SessionDep, TokenDep
from ecoheat_server.session import SessionError
from ecoheat_server.sources import SourceUnavailable

router = APIRouter(prefix="/api", tags=["session"])

# The vocabularies as enums of the schema (/openapi.json lists the names), from their registries.
ScenarioName = Literal[NAMED_SCENARIOS]  # type: ignore[valid-type]
HeatingName = Literal[HEATING_MODES]  # type: ignore[valid-type]
DrivingName = Literal[tuple(DRIVING_MODES)]  # type: ignore[valid-type]


def _listing(names, describe) -> str:
    return "; ".join(f"`{n}`: {describe(n)}" for n in names)


class SessionRequest(BaseModel):
    """Change the session. ``start``/``reset`` take optional new run parameters; ``stop`` none."""

    model_config = ConfigDict(extra="forbid", strict=True)
    action: Literal["start", "stop", "reset"] = Field(
        description="start: a new run (if none is running); stop: end the run; reset: stop and "
                    "start again with the new parameters")
    scenario: ScenarioName | None = Field(
        default=None, description=_listing(NAMED_SCENARIOS, lambda n: SCENARIOS[n][1]))
    ambient_c: float | None = Field(default=None, ge=-40.0, le=40.0,
                                    description="ambient temperature, C")
    heating: HeatingName | None = Field(
        default=None, description=_listing(HEATING_MODES, lambda n: STRATEGIES[n].description))
    driving: DrivingName | None = Field(default=None, description=_listing(DRIVING_MODES, DRIVING_MODES.get))
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1,
                             description="driver and traffic seed (the trip's key with the rest)")
    speedup: float | None = Field(default=None, gt=0.0, le=100.0,
                                  description="sim: wall-clock pacing, 1 = real time")
    cold_start: bool | None = Field(
        default=None, description="sim: start cold (coolant, engine and cabin at ambient); "
                                  "clears soak_min")
    soak_min: float | None = Field(
        default=None, ge=0.0, le=SOAK_MAX_MIN,
        description="sim: start after this many minutes parked from warm; clears cold_start")

    @model_validator(mode="after")
    def _one_start(self):
        if self.cold_start and self.soak_min is not None:
            raise ValueError("cold_start and soak_min exclude each other")
        return self

    def run_changes(self) -> dict:
        """The run parameters this request changes (a start condition replaces the other)."""
        changes = self.model_dump(exclude={"action"}, exclude_none=True)
        if "soak_min" in changes:
            changes["cold_start"] = False
        elif changes.get("cold_start"):
            changes["soak_min"] = None
        return changes

    @field_validator("ambient_c", "speedup", "soak_min")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("must be finite")
        return v


class SessionResponse(BaseModel):
    """The session after the change."""

    model_config = ConfigDict(extra="forbid")
    params: RunParams = Field(description="the run's parameters (the trip's key)")
    tick_hz: float = Field(description="the loop's tick rate, Hz")
    run: RunStats = Field(description="the run after the change")


@router.post("/session", response_model=SessionResponse,
             responses={401: {"description": "missing bearer token"},
                        403: {"description": "wrong token or session control disabled"},
                        409: {"description": "run in progress, or the mode cannot run here"},
                        413: {"description": "body too large"}})
def post_session(req: SessionRequest, session: SessionDep, _: TokenDep) -> SessionResponse:
    """Start, stop or reset the run (bearer token required)."""
    changes = req.run_changes()
    if req.action == "stop" and changes:
        raise HTTPException(422,
                            detail="stop takes no run parameters")
    try:
        if req.action == "start":
            s = session.start(**changes)
        elif req.action == "stop":
            s = session.stop()
        else:
            s = session.reset(**changes)
    except (SessionError, SourceUnavailable) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return SessionResponse(**s)
