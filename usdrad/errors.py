"""User-facing errors: one line naming the file and prim, no traceback."""

from __future__ import annotations


class UsdradError(Exception):
    """A problem with the user's input or request (exit code 2).

    Parameters
    ----------
    message : str
        What is wrong, in a phrase a user can act on.
    file : str, optional
        The file the problem is in.
    prim : str, optional
        The prim path the problem is at.
    """

    def __init__(self, message: str, file: str | None = None, prim: str | None = None):
        super().__init__(message)
        self.message = message
        self.file = file
        self.prim = prim

    def __str__(self) -> str:
        where = ":".join(str(p) for p in (self.file, self.prim) if p)
        return f"{where}: {self.message}" if where else self.message


class BakeInterrupted(BaseException):
    """Raised when a bake is stopped by a signal; carries the exit status.

    A BaseException, like KeyboardInterrupt, so that no ``except Exception`` on the way
    (pxr's own module initialisation has some) can swallow it."""

    def __init__(self, signum: int):
        super().__init__(f"interrupted by signal {signum}")
        self.signum = signum


#: Signal received and not yet acted on (see :func:`raise_if_interrupted`).
_pending: int | None = None


def note_signal(signum: int | None) -> None:
    """Remember a signal (None forgets). The handler also raises BakeInterrupted at once,
    but an exception raised inside Python code that USD's C++ calls (it imports its Python
    modules lazily) is turned into a USD error and lost; the note survives that."""
    global _pending
    _pending = signum


def raise_if_interrupted() -> None:
    """Raise BakeInterrupted if a signal came in, e.g. before the output is renamed."""
    if _pending is not None:
        raise BakeInterrupted(_pending)
