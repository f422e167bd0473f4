"""Errors a user can fix. The CLI prints them as one line and exits non-zero."""


class ClfusionError(Exception):
    """Base class: anything raised as this is shown to the user without a traceback."""


class DataError(ClfusionError):
    """The data (a manifest, a file, an array) cannot be used; the message names file and row."""


class UsageError(ClfusionError):
    """Arguments or options that cannot work (unknown name, bad value): exit status 2."""
