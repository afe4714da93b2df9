"""The one exception a user mistake raises: main prints its message on one line and exits 2."""


class UserError(Exception):
    """Bad input: a wrong id, path, value or file. The message says what to do."""
