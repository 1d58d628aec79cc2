"""FastAPI dependencies (``Annotated`` aliases): settings, session, broadcaster, bearer token;
and the DNS-rebinding guard's rules (``allowed_host``, ``same_origin``)."""

from __future__ import annotations

import hmac
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Request, WebSocket, status

from ecoheat_server.broadcast import Broadcaster
from ecoheat_server.session import Session
from ecoheat_server.settings import TOKEN_ENV, Settings

DEFAULT_ALLOWED_HOSTS = ("127.0.0.1", "localhost", "::1")  # Settings.allowed_hosts' default
_WILDCARD_BINDS = ("", "0.0.0.0", "::")


def split_host(value: str) -> tuple[str, int | None] | None:
    """``name[:port]`` / ``[v6]:port`` -> (lower-case name, port or None); None if malformed."""
    value = value.strip().lower()
    if not value or any(c in value for c in "/@?#\\ "):
        return None
    if value.startswith("["):
        name, sep, rest = value[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            return None
        port_s = rest[1:] if rest else ""
    elif value.count(":") > 1:  # a bare IPv6 literal (allowed_hosts entries: "::1")
        name, port_s = value, ""
    else:
        name, _, port_s = value.partition(":")
    if port_s:
        if not port_s.isdigit() or not 0 < int(port_s) < 65536:
            return None
        return name, int(port_s)
    return name, None


def allowed_hosts(settings) -> list[tuple[str, int | None]]:
    """The allow-list: ``settings.allowed_hosts`` (an entry without a port stands for the
    configured port), plus the bind address when it is a concrete one."""
    names = list(getattr(settings, "allowed_hosts", None) or DEFAULT_ALLOWED_HOSTS)
    bind = str(getattr(settings, "host", "") or "")
    if bind not in _WILDCARD_BINDS:
        names.append(bind)
    out = []
    for n in names:
        hp = split_host(str(n))
        if hp is not None:
            out.append(hp)
    return out


def allowed_host(host_header: str | None, settings, allow=None) -> bool:
    """Whether a request's Host header names this server: a name of the allow-list, with the
    configured port (an entry's own port, if it has one) or none. The guard against DNS
    rebinding, where a hostile name resolves to this machine and the page's Origin equals its
    Host, so that no Origin check alone can catch it."""
    hp = split_host(host_header or "")
    if hp is None:
        return False
    name, port = hp
    own_port = getattr(settings, "port", None)
    for a_name, a_port in (allow if allow is not None else allowed_hosts(settings)):
        if name != a_name:
            continue
        if port is None:
            return True
        if a_port is not None:
            if port == a_port:
                return True
        elif not own_port or port == own_port:  # port 0: chosen by the OS, any
            return True
    return False


def same_origin(origin: str | None, host_header: str) -> bool:
    """No Origin (not a browser) or an Origin naming exactly the request's Host."""
    if origin is None:
        return True
    try:
        netloc = urlsplit(origin).netloc
    except ValueError:
        return False
    return bool(netloc) and netloc.lower() == host_header.strip().lower()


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
