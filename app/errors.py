"""Errors a user can cause: the CLI prints their message as one line and exits non-zero."""


class UserError(Exception):
    """A problem with the user's input or setup (bad flag, unreachable host, bad file)."""

    exit_code = 1


class NotAvailableYet(UserError):
    """A requested mode exists in the CLI but its adapters are not built yet."""

    exit_code = 2
