"""The `usv` command: one subcommand per module in `tools.commands`.

Each command module exposes ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed arguments and returning an exit code. Errors the
user can fix (``daemon.errors.USER_ERRORS``: a bad scenario, a plan that does not parse, a
vessel that cannot be controlled) are reported as one line on stderr with exit code 2;
nothing else is caught here.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from daemon.errors import USER_ERRORS
from tools import commands


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand, or with ``command`` alone when
    that names one: its module alone is imported (``usv daemon`` then never loads the
    planner's numba, the plots or the plant, about 120 MB of the boat's memory)."""
    parser = argparse.ArgumentParser(
        prog="usv", description="Autonomous surface vessel: plan, learn and drive."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    names = sorted(m.name for m in pkgutil.iter_modules(commands.__path__)
                   if not m.name.startswith("_"))
    for name in [command] if command in names else names:
        importlib.import_module(f"tools.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `usv` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        print(f"usv {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
