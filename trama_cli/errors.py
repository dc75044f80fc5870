"""The one exception type a user can cause.

Anything raised as `UserError` reaches the terminal as a single line naming the fix
and exit code 2 (see `trama_cli.cli.common.App`). Raise it *before* touching disk.
"""


class UserError(Exception):
    """Bad input from the user: an unknown name, a bad override, a missing or corrupt run."""
