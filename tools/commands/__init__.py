"""Subcommands of `usv`; each module has ``register(subparsers)`` (see ``tools.cli``)."""
