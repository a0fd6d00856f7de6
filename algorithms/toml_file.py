"""Reading a TOML input file with one-line errors (vessel, scenario, daemon config, truth and
map files), and the one rule every reader applies to keys: a key the format does not have is
an error naming the file, the key and the nearest valid key (a typo is never ignored)."""

from __future__ import annotations

import difflib
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path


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
