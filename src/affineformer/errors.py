"""User-facing errors: the CLI turns these into a one-line message and exit code 2."""


class UserError(Exception):
    """Bad input from the user (missing file, corrupt image, bad option...).

    The CLI prints ``error: <message>`` on one line and exits with status 2, without a traceback.
    """
