"""Server settings: one record, read from the environment (``ECOHEAT_*``) and the CLI."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

TOKEN_ENV = "ECOHEAT_TOKEN"
MIN_TOKEN_CHARS = 16  # shorter tokens are refused at start: guessable


def _web_dir() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here / "web", here.parent.parent / "web"):  # installed wheel | source tree
        if (cand / "index.html").is_file():
            return cand
    return here.parent.parent / "web"


@dataclass(frozen=True, kw_only=True)
class Settings:
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None  # bearer token for session control; None = control disabled (403)
    max_body_bytes: int = 16 * 1024
    send_timeout_s: float = 1.0
    ws_max_message_bytes: int = 1024  # tablets are read-only: anything bigger is abuse
    max_clients: int = 200
    runs_dir: Path = Path("runs")
    web_dir: Path = field(default_factory=_web_dir)

    @classmethod
    def from_env(cls, **overrides) -> "Settings":
        token = os.environ.get(TOKEN_ENV) or None
        if token is not None and len(token) < MIN_TOKEN_CHARS:
            raise ValueError(f"{TOKEN_ENV} is shorter than {MIN_TOKEN_CHARS} characters")
        base = {"token": token}
        if os.environ.get("ECOHEAT_RUNS_DIR"):
            base["runs_dir"] = Path(os.environ["ECOHEAT_RUNS_DIR"])
        base.update(overrides)
        return cls(**base)
