class PedsnnError(Exception):
    """A user mistake or bad input: the CLI prints the message on one line and exits non-zero."""


class DataWarning(UserWarning):
    """Data issues that do not stop a run (leaky protocol, single-class test split, ...); the CLI
    prints them as one `warning: ...` line each."""
