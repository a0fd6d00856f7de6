"""Reading a TOML input file with one-line errors (vessel, scenario, daemon config, truth and
map files), and the one rule every reader applies to keys: a key the format does not have is
an error naming the file, the key and the nearest valid key (a typo is never ignored).

A format declared as msgspec Structs (``forbid_unknown_fields``, each default and bound
written once, in the declaration) is read by ``decode``: msgspec's own ``convert`` stops at
the first problem, so each value is converted on its own and every problem is reported at
once, as ``FILE: key.path = value (expected ...)``, the expectation told by the declared
type (a ``Meta(description=...)`` says it in words where the bounds cannot).
"""

from __future__ import annotations

import difflib
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import msgspec
from msgspec import inspect

S = TypeVar("S", bound=msgspec.Struct)
_BAD = object()


def read_toml(path: Path, what: str, error: type[Exception]) -> dict:
    """The parsed contents of ``path``; ``error`` with one line if it cannot be read or is
    not TOML (``what`` names the kind of file: "vessel", "scenario", "config")."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} file {path}: {exc.strerror}") from None
    return parse_toml(text, str(path), error)


def parse_toml(text: str, where: str, error: type[Exception]) -> dict:
    """``text`` parsed as TOML; ``error`` naming ``where`` if it is not valid."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: not valid TOML ({exc})") from None


def unknown_keys(table: Mapping[str, object], valid: Iterable[str], where: str,
                 path: str = "") -> list[str]:
    """One line per key of ``table`` that is not in ``valid``: ``where`` (the file), the key
    (under the dotted table ``path``) and the nearest valid key, or the valid keys."""
    valid = sorted(valid)
    lines = []
    for key in table:
        if key in valid:
            continue
        near = difflib.get_close_matches(key, valid, n=1)
        hint = f"did you mean {near[0]}?" if near else f"valid keys: {', '.join(valid) or 'none'}"
        lines.append(f"{where}: unknown key '{path + '.' if path else ''}{key}' ({hint})")
    return lines


def check_keys(table: Mapping[str, object], valid: Iterable[str], where: str,
               error: type[Exception], path: str = "") -> None:
    """Raise ``error`` with one line per unknown key of ``table`` (see ``unknown_keys``)."""
    lines = unknown_keys(table, valid, where, path)
    if lines:
        raise error("\n".join(lines))


def decode(data: object, cls: type[S], where: str) -> tuple[S | None, list[str]]:
    """``data`` (parsed TOML) as the Struct ``cls``, and one line per problem: a bad or
    unknown key, or a missing required one. A bad value is left out so its default stands
    in (a table lacking a required key, too); the result is None only when that leaves
    ``cls`` without a required key."""
    problems: list[str] = []
    cleaned = _checked(data, cls, "", where, problems)
    try:
        return msgspec.convert({} if cleaned is _BAD else cleaned, cls), problems
    except msgspec.ValidationError:
        return None, problems


def problem(where: str, key: str, value: object, expected: str) -> str:
    """The line for one bad value: ``FILE: key = value (expected ...)``."""
    return f"{where}: {key or '(top level)'} = {value!r} (expected {expected})"


def struct_of(typ: Any) -> type[msgspec.Struct] | None:
    """The Struct that ``typ`` is (or that ``typ | None`` holds)."""
    if isinstance(typ, type) and issubclass(typ, msgspec.Struct):
        return typ
    if isinstance(typ, types.UnionType) or typing.get_origin(typ) is typing.Union:
        structs = [t for t in typing.get_args(typ) if struct_of(t) is not None]
        return structs[0] if len(structs) == 1 else None
    return None


def _checked(value: object, typ: Any, path: str, where: str, problems: list[str]) -> object:
    cls = struct_of(typ)
    if cls is not None:
        if not isinstance(value, dict):
            problems.append(problem(where, path, value, "a table"))
            return _BAD
        fields = {f.encode_name: f for f in msgspec.structs.fields(cls)}
        out, complete = {}, True
        for name, f in fields.items():
            key = f"{path}.{name}" if path else name
            checked = _checked(value[name], f.type, key, where, problems) if name in value else (
                _BAD)
            if checked is not _BAD:
                out[name] = checked
            elif f.required:
                complete = False
                if name not in value:
                    problems.append(problem(where, key, "<missing>", expected(f.type)))
        problems.extend(unknown_keys(value, fields, where, path))
        return out if complete else _BAD
    try:
        msgspec.convert(value, typ)
    except msgspec.ValidationError:
        problems.append(problem(where, path, value, expected(typ)))
        return _BAD
    if isinstance(value, float) and not math.isfinite(value):  # TOML has inf and nan
        problems.append(problem(where, path, value, expected(typ)))
        return _BAD
    return value


def expected(typ: Any) -> str:
    """What a value of the declared type ``typ`` is, in words."""
    return _words(inspect.type_info(typ))


def _words(info: inspect.Type) -> str:
    if isinstance(info, inspect.Metadata):
        return (info.extra_json_schema or {}).get("description") or _words(info.type)
    if isinstance(info, inspect.FloatType | inspect.IntType):
        low = (f"> {info.gt:g}" if getattr(info, "gt", None) is not None
               else f">= {info.ge:g}" if info.ge is not None else "")
        high = (f"< {info.lt:g}" if getattr(info, "lt", None) is not None
                else f"<= {info.le:g}" if info.le is not None else "")
        if isinstance(info, inspect.IntType) and info.ge is not None and info.le is not None:
            return f"a whole number in {info.ge}..{info.le}"
        kind = "a whole number" if isinstance(info, inspect.IntType) else "a number"
        return " ".join([kind, " and ".join(b for b in (low, high) if b)]).strip()
    if isinstance(info, inspect.LiteralType):
        return f"one of {', '.join(map(str, info.values))}"
    if isinstance(info, inspect.BoolType):
        return "true or false"
    if isinstance(info, inspect.StrType):
        return "a string"
    if isinstance(info, inspect.ListType | inspect.VarTupleType):
        return f"a list of {_words(info.item_type).removeprefix('a ')}s"
    if isinstance(info, inspect.UnionType):
        return " or ".join(_words(t) for t in info.types if not isinstance(t, inspect.NoneType))
    if isinstance(info, inspect.StructType | inspect.DictType):
        return "a table"
    return type(info).__name__
