"""USD's own diagnostics, held back while a command runs so that a failure is one line."""

from __future__ import annotations

import re
from collections import Counter
from contextlib import contextmanager

from pxr import Tf

#: USD's report of a composition error as each stage over the input composes it (the bake's
#: reading, writing and validation stages each repeat them): usdrad names every composition
#: error itself (usdrad.usd.stage), as a refusal or a warning.
_COMPOSITION = re.compile(r"^(?:In <[^>]*>: )?(?:Could not (?:open asset|load sublayer) @|"
                          r".*Cannot determine file format for @)", re.S)
#: The stage USD was composing when it spoke: differs per stage, says nothing to a user.
_CONTEXT = re.compile(r"\s*\((?:instantiating|recomposing) stage on stage @[^@]*@ <0x[0-9a-f]+>\)"
                      r"\s*$")


def condense(messages) -> list[str]:
    """USD's diagnostic messages as usdrad's warning lines: composition reports dropped (see
    ``_COMPOSITION``), each other message once, on one line, with the count of its repeats."""
    counts: Counter = Counter()
    for text in messages:
        text = " ".join(_CONTEXT.sub("", str(text or "")).split())
        if text and not _COMPOSITION.match(text):
            counts[text] += 1
    return [t if n == 1 else f"{t} ({n} times)" for t, n in counts.items()]


@contextmanager
def held():
    """Hold USD's errors and warnings while the block runs.

    Yields a list that, when the block succeeds, holds their messages (:func:`condense`:
    one line each, counted) for the caller to show as warnings; on failure they are dropped
    (the failure says what matters).
    """
    notes: list[str] = []
    with Tf.DiagnosticTrap() as trap:
        try:
            yield notes
        except BaseException:
            trap.Clear()
            raise
        notes.extend(condense(d.commentary for d in (*trap.GetErrors(), *trap.GetWarnings())))
        trap.Clear()
