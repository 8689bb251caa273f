"""Errors that the command line turns into one clear message and exit status 2."""

from __future__ import annotations


class InputError(ValueError):
    """A malformed or inconsistent input, refused before anything is simulated.

    The message names the file, the field, the value and what is allowed; the CLI prints it
    alone (no traceback) and exits with status 2.
    """

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        self.reason = message  # the message without its file/field prefix
        self.file = file
        self.field = field
        prefix = ""
        if file is not None:
            prefix += f"{file}: "
        if field is not None:
            prefix += f"{field}: "
        super().__init__(prefix + message)


class SimulationError(RuntimeError):
    """The simulator failed while running (SUMO's own error text is part of the message)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that every ``finally`` (SUMO's temporary
    directory, the logger's temporary file, a sweep's child processes) cleans up."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def terminate_as_interrupt():
    """Turn SIGTERM into :class:`Terminated` in this process (main thread only).

    Returns
    -------
    The previous handler, or None when it could not be installed (not the main thread).
    """
    import signal

    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread (e.g. called from a worker)
        return None
