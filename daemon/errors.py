"""Errors a user can fix, reported by the CLI and the daemon as one line."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from a person: a file, a key, a plan string, a command-line value.

    The message is one line that names what is wrong and where. Library errors of the same
    nature (``ModelError``, ``ScenarioError``, ``PlanError``, ``CodecError``...) are
    converted to this at the CLI edge.
    """
