"""Subcommands of ``mirrax``: one module each, registered by mirrax.cli."""


class CommandError(Exception):
    """A user-facing failure: printed as one line on stderr, exit code 2."""
