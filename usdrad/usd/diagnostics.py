"""USD's own diagnostics, held back while a command runs so that a failure is one line."""

from __future__ import annotations

from contextlib import contextmanager

from pxr import Tf


@contextmanager
def held():
    """Hold USD's errors and warnings while the block runs.

    Yields a list that, when the block succeeds, holds their messages (each once) for the
    caller to show as warnings; on failure they are dropped (the failure says what matters).
    """
    notes: list[str] = []
    with Tf.DiagnosticTrap() as trap:
        try:
            yield notes
        except BaseException:
            trap.Clear()
            raise
        notes.extend(dict.fromkeys(d.commentary for d in (*trap.GetErrors(),
                                                            *trap.GetWarnings())))
        trap.Clear()
