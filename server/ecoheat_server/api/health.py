from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from ecoheat_core import __version__

router = APIRouter(prefix="/api", tags=["status"])


class Health(BaseModel):
    """The HTTP server answers."""

    model_config = ConfigDict(extra="forbid")
    ok: bool = Field(description="always true when the server answers")
    version: str = Field(description="the ecoheat package's version")


@router.get("/health", response_model=Health)
def health() -> Health:
    """Liveness: the HTTP server answers (says nothing about the run; see /api/status)."""
    return Health(ok=True, version=__version__)
