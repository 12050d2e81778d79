class PedsnnError(Exception):
    """A user mistake or bad input: the CLI prints the message on one line and exits non-zero."""


class InputShapeError(PedsnnError, ValueError):
    """A model given a tensor it cannot take (wrong shape, no frames, an empty batch): one line in the
    CLI, and still a ValueError for code calling the model directly."""


class DataWarning(UserWarning):
    """Data issues that do not stop a run (leaky protocol, single-class test split, ...); the CLI
    prints them as one `warning: ...` line each."""
