"""Reading a TOML input file with one-line errors (vessel, scenario and daemon config files)."""

from __future__ import annotations

import tomllib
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
