"""The error every user-facing mistake raises: bad files, keys, values, or a robot that says no.

The CLI prints these as one line (no traceback) and exits non-zero; anything else is a bug.
"""


class TenslabError(ValueError):
    """A problem with the user's input or set-up; the message says what and where."""
