"""Strict loading of parameter files (TOML) into frozen, keyword-only dataclasses.

Every key carries its unit in its name. A file with an unknown key, a missing key, a value of the
wrong type or a value outside the range declared on the field is refused with the key named.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Any, TypeVar

PARAMS_DIR = Path(__file__).resolve().parent

T = TypeVar("T")


class ParamError(ValueError):
    """A parameter file is malformed or a value is out of range (the message names the key)."""


def bounded(default: Any = dataclasses.MISSING, *, lo: float | None = None,
            hi: float | None = None, doc: str = "") -> Any:
    """A dataclass field with a declared valid range, checked at load."""
    meta = {"lo": lo, "hi": hi, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _check_value(cls_name: str, key: str, value: Any, f: dataclasses.Field) -> Any:
    where = f"{cls_name}.{key}"
    if isinstance(value, list):
        try:
            value = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ParamError(f"{where}: expected a list of numbers") from None
        items = value
    elif isinstance(value, bool) or not isinstance(value, (int, float, str)):
        if isinstance(value, bool):
            return value
        raise ParamError(f"{where}: unsupported value {value!r}")
    elif isinstance(value, str):
        return value
    else:
        value = float(value)
        items = (value,)
    lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
    for v in items:
        if not math.isfinite(v):
            raise ParamError(f"{where}: value {v!r} is not finite")
        if lo is not None and v < lo:
            raise ParamError(f"{where}: value {v!r} below the allowed minimum {lo}")
        if hi is not None and v > hi:
            raise ParamError(f"{where}: value {v!r} above the allowed maximum {hi}")
    return value


def strict_fields(cls: type, data: dict[str, Any]) -> tuple[dict, str | None, str | None]:
    """The fields of dataclass ``cls`` that ``data`` gives (name -> field, in field order), the
    first key of ``data`` that is no field, and the first required field it lacks (``None``
    when there is none): what every strict reader of a dataclass checks first."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    missing = [n for n, f in fields.items() if n not in data and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    return ({n: f for n, f in fields.items() if n in data}, unknown[0] if unknown else None,
            missing[0] if missing else None)


def from_mapping(cls: type[T], data: dict[str, Any], *, source: str = "") -> T:
    """Build ``cls`` from a mapping, strictly."""
    prefix = f"{source}: " if source else ""
    present, unknown, missing = strict_fields(cls, data)
    if unknown:
        raise ParamError(f"{prefix}unknown key {cls.__name__}.{unknown}")
    if missing:
        raise ParamError(f"{prefix}missing key {cls.__name__}.{missing}")
    kwargs = {}
    for name, f in present.items():
        try:
            kwargs[name] = _check_value(cls.__name__, name, data[name], f)
        except ParamError as exc:
            raise ParamError(f"{prefix}{exc}") from None
    return cls(**kwargs)


def load_toml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParamError(f"{path}: parameter file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(f"{path}: not valid TOML ({exc})") from None


def load_json(path: str | Path, what: str, hint: str) -> Any:
    """A JSON data file, or ``ParamError`` naming the file: ``what`` not found (``hint`` says how
    to make it) or not valid JSON."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ParamError(f"{path}: {what} not found ({hint})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ParamError(f"{path}: not valid JSON ({exc})") from None


def load_section(cls: type[T], path: str | Path, section: str) -> T:
    data = load_toml(path)
    if section not in data:
        raise ParamError(f"{path}: missing section [{section}]")
    return from_mapping(cls, data[section], source=str(path))
