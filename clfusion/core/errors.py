"""Errors a user can fix. The CLI prints them as one line and exits non-zero."""


class ClfusionError(Exception):
    """Base class: anything raised as this is shown to the user without a traceback."""


class DataError(ClfusionError):
    """The data (a manifest, a file, an array) cannot be used; the message names file and row."""


class UsageError(ClfusionError):
    """Arguments or options that cannot work (unknown name, bad value): exit status 2."""


class SampleError(DataError):
    """One sample of a batch handed to a modality cannot be used.

    Modalities see decoded arrays, not files, so they can only say *which* sample failed;
    ``index`` lets the runner replace it with the sample's origin (its manifest row and file),
    which is what a user can act on.
    """

    def __init__(self, what: str, index: int, reason: str) -> None:
        super().__init__(f"{what} sample {index}: {reason}")
        self.index = index
        self.reason = reason
