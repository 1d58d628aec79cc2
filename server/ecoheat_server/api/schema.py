from __future__ import annotations

from fastapi import APIRouter

from ecoheat_server.frame import frame_json_schema

router = APIRouter(prefix="/api/schema", tags=["schema"])


@router.get("/frame.json")
def frame_schema() -> dict:
    """JSON Schema of the websocket frame of ``/ws/advisory`` (docs/wire-format.md)."""
    return frame_json_schema()
