"""JSON payloads of the bus messages: one encoder, one decoder, one schema per type.

zenoh publishes these payloads and the MCAP recorder logs them with these schemas
(schema encoding ``jsonschema``, message encoding ``json``, which Foxglove displays), so
a ground station, a log tool and Foxglove read the same thing. Every payload is a flat
JSON object of the dataclass's fields plus ``"version": SCHEMA_VERSION``; enums are their
string values, tuples are arrays. Schemas are derived from the dataclasses' type hints,
so a field added in ``daemon.messages`` appears everywhere at once.

``decode`` checks every field's type (it is also the validation of what arrives from the
network) and raises PayloadError with the field's path.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import types
import typing
from enum import Enum
from functools import cache
from typing import Any, TypeVar

from daemon.messages import TOPICS

SCHEMA_VERSION = 1
T = TypeVar("T")


class PayloadError(ValueError):
    """A payload that does not match its schema; the message names the field."""


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def to_dict(message: Any) -> dict[str, Any]:
    """The message as a JSON-ready dict with the version field."""
    return {"version": SCHEMA_VERSION, **_jsonable(message)}


def encode(message: Any) -> bytes:
    """The message's JSON payload (UTF-8)."""
    return json.dumps(to_dict(message), separators=(",", ":")).encode()


def _type_schema(hint: Any) -> dict[str, Any]:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return {"anyOf": [_type_schema(a) for a in args]}
    if hint is type(None):
        return {"type": "null"}
    if hint is bool:
        return {"type": "boolean"}
    if hint is int:
        return {"type": "integer"}
    if hint is float:
        return {"type": "number"}
    if isinstance(hint, type) and issubclass(hint, Enum):
        return {"type": "string", "enum": [m.value for m in hint]}
    if hint is str:
        return {"type": "string"}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _type_schema(args[0])}
        return {"type": "array", "prefixItems": [_type_schema(a) for a in args],
                "minItems": len(args), "maxItems": len(args)}
    if dataclasses.is_dataclass(hint):
        return _object_schema(hint)
    raise TypeError(f"no JSON schema for {hint!r}")


def _object_schema(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    return {
        "type": "object",
        "title": cls.__name__,
        "properties": {f.name: _type_schema(hints[f.name]) for f in fields},
        "required": [f.name for f in fields
                     if f.default is dataclasses.MISSING
                     and f.default_factory is dataclasses.MISSING],
    }


@cache
def schema(cls: type) -> dict[str, Any]:
    """The JSON schema of a message type's payload."""
    body = _object_schema(cls)
    body["properties"] = {"version": {"type": "integer", "const": SCHEMA_VERSION},
                          **body["properties"]}
    body["description"] = (cls.__doc__ or "").strip().splitlines()[0]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **body}


def schema_name(cls: type) -> str:
    """The name a schema is registered under (MCAP schema name, zenoh documentation)."""
    return f"usv.{cls.__name__}"


def _decode_value(hint: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _decode_value(a, value, path)
            except PayloadError as exc:
                errors.append(str(exc))
        raise PayloadError(errors[0] if errors else f"{path}: must not be null")
    if hint is bool:
        if not isinstance(value, bool):
            raise PayloadError(f"{path}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise PayloadError(f"{path}: expected a whole number, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise PayloadError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise PayloadError(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if isinstance(hint, type) and issubclass(hint, Enum):
        try:
            return hint(value)
        except ValueError:
            choices = ", ".join(m.value for m in hint)
            raise PayloadError(f"{path}: expected one of {choices}, got {value!r}") from None
    if hint is str:
        if not isinstance(value, str):
            raise PayloadError(f"{path}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise PayloadError(f"{path}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode_value(args[0], v, f"{path}[{k}]") for k, v in enumerate(value))
        if len(value) != len(args):
            raise PayloadError(f"{path}: expected {len(args)} items, got {len(value)}")
        return tuple(_decode_value(a, v, f"{path}[{k}]")
                     for k, (a, v) in enumerate(zip(args, value, strict=True)))
    if dataclasses.is_dataclass(hint):
        return _decode_object(hint, value, path)
    raise TypeError(f"cannot decode {hint!r}")


def _decode_object(cls: type[T], data: Any, path: str) -> T:
    if not isinstance(data, dict):
        raise PayloadError(f"{path}: expected an object, got {data!r}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        where = f"{path}.{f.name}" if path else f.name
        if f.name in data:
            kwargs[f.name] = _decode_value(hints[f.name], data[f.name], where)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise PayloadError(f"{where}: missing")
    return cls(**kwargs)


def from_dict(cls: type[T], data: Any) -> T:
    """A message from its JSON-ready dict (the version must match)."""
    if not isinstance(data, dict):
        raise PayloadError(f"expected a JSON object, got {type(data).__name__}")
    if data.get("version") != SCHEMA_VERSION:
        raise PayloadError(f"version: expected {SCHEMA_VERSION}, got {data.get('version')!r}")
    return _decode_object(cls, data, "")


def decode(cls: type[T], payload: bytes | str) -> T:
    """A message from its JSON payload, or PayloadError naming what is wrong."""
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise PayloadError(f"not JSON ({exc})") from None
    except RecursionError:  # json.loads raises it, not ValueError, on deep nesting
        raise PayloadError(f"JSON nested deeper than the decoder's limit (about "
                           f"{sys.getrecursionlimit():,} levels)") from None
    return from_dict(cls, data)


TOPIC_SCHEMAS: dict[str, dict[str, Any]] = {name: schema(cls) for name, cls in TOPICS.items()}
"""The schema of every bus topic, by topic name."""
