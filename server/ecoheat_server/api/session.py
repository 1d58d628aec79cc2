"""``POST /api/session``: start, stop or reset the run. The request's run fields are the run
configuration's (``loop.params.RunParams``, ``LiveSettings``): their types, ranges and docs are
read from there (``from_config``), so the schema's bounds are the CLI's and the grid's."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ecoheat_core.heating.registry import HEATING_MODES, STRATEGIES
from ecoheat_core.loop.params import LiveSettings, RunParams, describe
from ecoheat_core.loop.scenarios import DRIVING_MODES, NAMED_SCENARIOS, SCENARIOS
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


def from_config(model: type, name: str, *, type_=None, description: str | None = None,
                note: str = ""):
    """``model``'s field ``name`` as an optional request field (``None``: unchanged): its type
    (or ``type_``, a narrower one: a registry's names), range and doc (or ``description``), with
    ``note`` after the doc."""
    f = model.__pydantic_fields__[name]
    doc = description if description is not None else describe(model, name)
    return Annotated[(type_ or f.annotation) | None, *f.metadata,
                     Field(description=doc + (f"; {note}" if note else ""))]


class SessionRequest(BaseModel):
    """Change the session. ``start``/``reset`` take optional new run parameters; ``stop`` none."""

    model_config = ConfigDict(extra="forbid", strict=True)
    action: Literal["start", "stop", "reset"] = Field(
        description="start: a new run (if none is running); stop: end the run; reset: stop and "
                    "start again with the new parameters")
    scenario: from_config(RunParams, "scenario", type_=ScenarioName, description=_listing(
        NAMED_SCENARIOS, lambda n: SCENARIOS[n][1])) = None
    ambient_c: from_config(RunParams, "ambient_c") = None
    heating: from_config(RunParams, "heating", type_=HeatingName, description=_listing(
        HEATING_MODES, lambda n: STRATEGIES[n].description)) = None
    driving: from_config(RunParams, "driving", type_=DrivingName, description=_listing(
        DRIVING_MODES, DRIVING_MODES.get)) = None
    seed: from_config(RunParams, "seed", note="the trip's key with the rest") = None
    eco_cruise_mps: from_config(RunParams, "eco_cruise_mps", note="corridor eco") = None
    speedup: from_config(LiveSettings, "speedup") = None
    cold_start: from_config(RunParams, "cold_start", note="sim; clears soak_min") = None
    soak_min: from_config(RunParams, "soak_min", note="sim; clears cold_start") = None

    @model_validator(mode="after")
    def _one_start(self):
        if self.cold_start and self.soak_min is not None:
            raise ValueError("cold_start and soak_min exclude each other")
        return self

    def run_changes(self) -> dict:
        """The run parameters and live settings this request changes (a start condition
        replaces the other)."""
        changes = self.model_dump(exclude={"action"}, exclude_none=True)
        if "soak_min" in changes:
            changes["cold_start"] = False
        elif changes.get("cold_start"):
            changes["soak_min"] = None
        return changes


class SessionResponse(BaseModel):
    """The session after the change."""

    model_config = ConfigDict(extra="forbid")
    params: RunParams = Field(description="the run's parameters (the trip's key)")
    live: LiveSettings = Field(description="how the session runs it (pacing, live bus and feed)")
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
