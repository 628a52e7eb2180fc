"""The command line's argument parser: flags that need a command's work may come late."""

from __future__ import annotations

import argparse
import signal
from contextlib import contextmanager


@contextmanager
def interrupts_held():
    """A SIGINT while the block runs (a command's work being imported) is held until it ends,
    then raised as KeyboardInterrupt (for :func:`~usdrad.errors.starting`): raised inside a
    library's initialisation it can come out as something else (numpy's C extension reports
    an ImportError)."""
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        raise KeyboardInterrupt


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose flags may be added late: ``defer(add)`` runs ``add(self)``
    once, when this parser first parses its arguments or shows its help or usage.

    ``usdrad bake`` makes its method options' flags from the methods' own declarations
    (:mod:`usdrad.methods`), which import numba: deferred, they are built when ``usdrad
    bake`` runs (or shows its help), never for ``usdrad --help`` or ``--version``.
    Subparsers are made of the same class (argparse's default)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._deferred = []

    def defer(self, add) -> None:
        self._deferred.append(add)

    def complete(self) -> Parser:
        """Add the deferred flags now (SIGINT held meanwhile: they import the work); returns
        the parser."""
        if self._deferred:
            with interrupts_held():
                while self._deferred:
                    self._deferred.pop(0)(self)
        return self

    def parse_known_args(self, args=None, namespace=None):
        return super(Parser, self.complete()).parse_known_args(args, namespace)

    def format_help(self) -> str:
        return super(Parser, self.complete()).format_help()

    def format_usage(self) -> str:
        return super(Parser, self.complete()).format_usage()
