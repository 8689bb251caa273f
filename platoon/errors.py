"""Errors that the command line turns into one clear message and exit status 2, and SIGTERM
as an interrupt (so that every ``finally`` cleans up)."""

from __future__ import annotations

import signal


class InputError(ValueError):
    """A malformed or inconsistent input, refused before anything is simulated.

    The message names the file, the field, the value and what is allowed; the CLI prints it
    alone (no traceback) and exits with status 2.
    """

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        #: the message without its ``file: field:`` prefix (what :meth:`readdressed` keeps)
        self.reason = message
        self.file = file
        self.field = field
        prefix = ""
        if file is not None:
            prefix += f"{file}: "
        if field is not None:
            prefix += f"{field}: "
        super().__init__(prefix + message)

    def readdressed(self, *, file: str | None = None, field: str | None = None,
                    reason: str | None = None) -> InputError:
        """The same refusal addressed to another file or field (or with another reason):
        the parts are kept, so nothing is recovered by parsing the message."""
        return InputError(self.reason if reason is None else reason, file=file, field=field)


class MalformedFile(InputError):
    """A file that does not parse (a network, a route file): SUMO may say more, in its own
    terms, when it loads the same file."""


class SimulationError(RuntimeError):
    """The simulator failed while running (SUMO's own error text is part of the message)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that every ``finally`` (SUMO's temporary
    directory, the logger's temporary file, a sweep's child processes) cleans up."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def terminate_as_interrupt():
    """Turn SIGTERM into :class:`Terminated` for the duration of a command (main thread
    only); returns the previous handler (None when it could not be installed)."""
    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread (e.g. called from a worker)
        return None
