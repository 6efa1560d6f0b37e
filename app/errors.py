"""Errors a user can cause: the CLI prints their message as one line and exits non-zero."""


class UserError(Exception):
    """A problem with the user's input or setup (bad flag, unreachable host, bad file)."""

    exit_code = 1
