"""FastAPI dependencies (``Annotated`` aliases): settings, session, broadcaster, bearer token."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status

from ecoheat_server.broadcast import Broadcaster
from ecoheat_server.session import Session
from ecoheat_server.settings import TOKEN_ENV, Settings


def _state(conn):
    return conn.app.state


def get_settings(request: Request) -> Settings:
    return _state(request).settings


def get_session(request: Request) -> Session:
    return _state(request).session


def get_broadcaster(request: Request) -> Broadcaster:
    return _state(request).broadcaster


def ws_broadcaster(websocket: WebSocket) -> Broadcaster:
    return _state(websocket).broadcaster


def ws_settings(websocket: WebSocket) -> Settings:
    return _state(websocket).settings


def require_token(request: Request) -> None:
    """Bearer token check for anything that changes the session.

    401: no/ill-formed ``Authorization: Bearer`` header; 403: wrong token, or the server was
    started without ``ECOHEAT_TOKEN`` (session control disabled)."""
    settings: Settings = _state(request).settings
    header = request.headers.get("authorization", "")
    scheme, _, given = header.partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail="missing bearer token (Authorization: Bearer <token>)",
                            headers={"WWW-Authenticate": "Bearer"})
    if settings.token is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            detail=f"session control is disabled: start the server with "
                                   f"{TOKEN_ENV} set")
    if not hmac.compare_digest(given.strip().encode(), settings.token.encode()):
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="wrong bearer token")


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
BroadcasterDep = Annotated[Broadcaster, Depends(get_broadcaster)]
WsBroadcasterDep = Annotated[Broadcaster, Depends(ws_broadcaster)]
WsSettingsDep = Annotated[Settings, Depends(ws_settings)]
TokenDep = Annotated[None, Depends(require_token)]
