"""Errors shared by the server's entry points."""


class CliError(Exception):
    """A user error: printed as one line, exit code 2, no traceback."""
