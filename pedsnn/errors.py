class PedsnnError(Exception):
    """A user mistake or bad input: the CLI prints the message on one line and exits non-zero."""
