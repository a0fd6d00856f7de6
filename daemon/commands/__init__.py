"""Subcommands of `usv`; each module has ``register(subparsers)`` (see ``daemon.cli``)."""
