"""Server settings: one record (pydantic-settings), read from init arguments (the CLI), the
environment (``ECOHEAT_<FIELD>``, e.g. ``ECOHEAT_TOKEN``, ``ECOHEAT_PORT``) and a ``.env`` file in
the working directory, in that order of precedence; then the field's default."""

from __future__ import annotations

import ipaddress
import json
import math
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, ValidationError, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

ENV_PREFIX = "ECOHEAT_"
TOKEN_ENV = f"{ENV_PREFIX}TOKEN"
MIN_TOKEN_CHARS = 16  # shorter tokens are refused at start: guessable
ENV_FILE = ".env"


class SettingsError(ValueError):
    """Settings that cannot be used: one line naming the field (never its value: a token)."""


def _web_dir() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here / "web", here.parent.parent / "web"):  # installed wheel | source tree
        if (cand / "index.html").is_file():
            return cand
    return here.parent.parent / "web"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, env_file=ENV_FILE, env_file_encoding="utf-8", extra="ignore",
        frozen=True, hide_input_in_errors=True, validate_default=False)

    host: str = Field("127.0.0.1", description="bind address of `ecoheat serve`")
    port: int = Field(8000, description="TCP port of `ecoheat serve`")
    token: str | None = Field(
        None, repr=False, description=f"bearer token for session control (POST /api/session), at least "
                          f"{MIN_TOKEN_CHARS} characters; unset = session control disabled (403)")
    max_body_bytes: int = Field(16 * 1024, gt=0, description="largest request body (413 above)")
    send_timeout_s: float = Field(1.0, gt=0, description="a tablet that does not take a frame "
                                                         "within this is dropped")
    ws_max_message_bytes: int = Field(1024, gt=0, description="largest message a tablet may send "
                                                              "(tablets are read-only: more is abuse)")
    max_clients: int = Field(200, gt=0, description="most tablets connected at once")
    runs_dir: Path = Field(Path("runs"), description="directory of tick logs (and .blf, .rrd)")
    web_dir: Path = Field(default_factory=_web_dir, description="the tablet page's files")
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["127.0.0.1", "localhost", "::1"],
        description="Host header values the server answers to (DNS-rebinding guard); in the "
                    "environment a JSON list or comma-separated names")
    ws_connects_per_s: float = Field(20.0, gt=0, description="websocket connections accepted per "
                                                             "second (sustained rate)")
    ws_connect_burst: int = Field(40, gt=0, description="websocket connections accepted at once "
                                                        "above the sustained rate")
    max_clients_per_addr: int = Field(8, gt=0, description="most tablets connected at once from "
                                                           "one client address")
    ws_idle_timeout_s: float = Field(20.0, gt=0, description="a tablet that answers no "
                                     "websocket ping for this long (one that never reads) is "
                                     "closed: a ping every half of it, the pong due within the "
                                     "other half")
    request_timeout_s: float = Field(10.0, gt=0, description="a request's deadline: its line, "
                                     "headers and body complete within this of the connection's "
                                     "accept (the first) or of the previous response (each "
                                     "kept-alive one); else the connection is closed")
    keep_alive_timeout_s: float = Field(5.0, gt=0, description="a kept-alive connection that "
                                        "sends nothing for this long after a response is closed")
    max_connections_per_addr: int = Field(64, gt=0, description="most HTTP connections open at "
                                          "once from one client address (websockets are counted "
                                          "by max_clients_per_addr once upgraded); beyond: 429 "
                                          "and closed")
    api_requests_per_s: float = Field(10.0, gt=0, description="REST API (/api/...) requests per "
                                      "second from one client address (token bucket, sustained "
                                      "rate); beyond: 429 with Retry-After")
    api_burst: int = Field(40, gt=0, description="REST API requests at once from one client "
                                                 "address above the sustained rate")
    ws_control_per_s: float = Field(10.0, gt=0, description="websocket control frames (ping, "
                                    "pong) and ping messages a tablet may send per second (as "
                                    "many at once); beyond: closed (1008)")
    max_json_depth: int = Field(32, gt=0, description="deepest nesting of a JSON request body "
                                                      "(422 beyond)")
    loop_process: bool = Field(True, description="run the tick loop in a process of its own "
                               "(no web work can take its GIL); false: a thread of the server")
    v2i_allow: Annotated[list[str] | None, NoDecode] = Field(
        None, description="live V2I feed: sender networks read (CIDRs; `serve --v2i-allow`); "
                          "unset: loopback only. In the environment comma-separated")
    v2i_key: SecretStr | None = Field(
        None, description="live V2I feed: shared HMAC-SHA256 key of the datagrams (environment, "
                          "`.env` or `serve --v2i-key-file`, never the command line); unset: "
                          "no authentication")
    v2i_window_s: float = Field(2.0, gt=0, le=3600, description="live V2I feed with a key: a "
                                "datagram sent more than this before its sender's newest is "
                                "refused as stale, s")

    @field_validator("token", mode="before")
    @classmethod
    def _token_rule(cls, v):
        if v is None or (isinstance(v, str) and v == ""):
            return None  # an empty ECOHEAT_TOKEN is the same as none
        if isinstance(v, str) and len(v) < MIN_TOKEN_CHARS:
            raise ValueError(f"{TOKEN_ENV} is shorter than {MIN_TOKEN_CHARS} characters")
        return v

    @field_validator("v2i_key", mode="before")
    @classmethod
    def _key_rule(cls, v):
        if v is None or (isinstance(v, str) and v.strip() == ""):
            return None
        return v

    @field_validator("v2i_allow", mode="before")
    @classmethod
    def _cidr_list(cls, v):
        if isinstance(v, str):
            v = [a for a in v.replace(" ", ",").split(",") if a]
        if v is not None:
            for a in v:
                try:
                    ipaddress.ip_network(str(a), strict=False)
                except ValueError:
                    raise ValueError(f"{a!r} is not an address or CIDR") from None
        return v

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _host_list(cls, v):
        if isinstance(v, str):
            text = v.strip()
            if text.startswith("["):
                try:
                    return json.loads(text)
                except json.JSONDecodeError as exc:
                    raise ValueError(f"not a JSON list ({exc.msg})") from None
            return [h.strip() for h in text.split(",") if h.strip()]
        return v

    @field_validator("send_timeout_s", "ws_connects_per_s", "ws_idle_timeout_s", "request_timeout_s",
                     "keep_alive_timeout_s", "api_requests_per_s", "ws_control_per_s",
                     "v2i_window_s")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @classmethod
    def from_env(cls, **overrides) -> "Settings":
        """The settings from the environment and ``.env``, ``overrides`` (keyword arguments, e.g.
        the CLI's options; ``token=None`` disables session control) taking precedence. Raises ``SettingsError`` (a
        ``ValueError``) with one line naming the field."""
        try:
            return cls(**overrides)
        except ValidationError as exc:
            raise SettingsError(describe_error(exc)) from None


def describe_error(exc: ValidationError) -> str:
    """One line for a settings ``ValidationError``: field, where to set it, the reason."""
    parts = []
    for err in exc.errors(include_input=False, include_url=False):
        field = ".".join(str(x) for x in err.get("loc", ())) or "settings"
        msg = err.get("msg", "invalid")
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        env = f"{ENV_PREFIX}{str(err['loc'][0]).upper()}" if err.get("loc") else ""
        parts.append(f"{field} ({env}): {msg}" if env and env not in msg else f"{field}: {msg}")
    return "settings: " + "; ".join(parts)
