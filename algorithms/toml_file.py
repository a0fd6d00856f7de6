"""Reading a TOML input file with one-line errors (vessel, scenario and daemon config files)."""

from __future__ import annotations

import difflib
import tomllib
from collections.abc import Iterable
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


def reject_unknown_keys(
    table: dict, allowed: Iterable[str], where: str, error: type[Exception]
) -> None:
    """``error`` naming the first key of ``table`` not in ``allowed``, with the nearest
    valid key as a 'did you mean' when one is close (a typo must not silently mean default)."""
    allowed = sorted(allowed)
    for key in table:
        if key not in allowed:
            near = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean '{near[0]}'?)" if near else ""
            raise error(f"{where}: unknown key '{key}'{hint}; valid keys: {', '.join(allowed)}")
