"""Command line: parses arguments and calls the importable API, nothing more.

One module per subcommand (:mod:`~usdrad.cli.bake_command`,
:mod:`~usdrad.cli.compose_command`, :mod:`~usdrad.cli.render_command`,
:mod:`~usdrad.cli.report_command`, :mod:`~usdrad.cli.inspect_command`: named ``*_command``
so that none shares a name with the API module it calls); this one runs them. Each registers
its flags (imports nothing heavy: ``usdrad --help`` and ``--version`` take a fraction of a
second) and imports its work in its ``load()``, which runs when the command does, under
:func:`~usdrad.errors.starting` (a SIGINT while numba, pxr and Embree load is one line and
exit 130).

Exit codes: 0 ok, 2 user error (one line, no traceback), 1 internal error,
130 / 143 interrupted by SIGINT / SIGTERM before any output was moved into place (once the
outputs are in place the command has succeeded: a later signal gives 0 and a note).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from ..errors import (
    BakeInterrupted,
    UsdradError,
    committed,
    finished,
    note_signal,
    on_signal,
    pending_signal,
    raise_if_interrupted,
    starting,
)
from ..version import VERSION
from . import (
    bake_command,
    compose_command,
    inspect_command,
    render_command,
    report_command,
)
from .parser import Parser, interrupts_held

SUBCOMMANDS = (bake_command, compose_command, render_command, report_command, inspect_command)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="usdrad", description="USD-native Monte Carlo radiosity baker.")
    parser.add_argument("--version", action="version", version=f"usdrad {VERSION}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for command in SUBCOMMANDS:
        command.register(sub)
    return parser


def _numeric_options(parser: argparse.ArgumentParser) -> set[str]:
    """Every option string, of every subcommand, that takes one number."""
    out = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= _numeric_options(sub)
        elif action.option_strings and action.nargs is None and (
                action.type in (int, float) or getattr(action.type, "__name__", "") == "_level"):
            out.update(action.option_strings)
    return out


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def joined_negatives(argv: list[str], options: set[str]) -> list[str]:
    """``--time -inf`` -> ``--time=-inf``: argparse takes a value that starts with '-' for an
    option unless it looks like ``-1`` or ``-.5``, so ``-inf``, ``-nan`` and ``-1e3`` got
    "expected one argument". A number after a numeric option is its value."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out += argv[i:]
            break
        if tok in options and i + 1 < len(argv) and argv[i + 1].startswith("-") and \
                _number(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def _on_signal(signum, frame):
    on_signal(signum)


def _name(signum: int) -> str:
    return "SIGINT" if signum == signal.SIGINT else "SIGTERM"


def load(args):
    """Import the command's work and USD's diagnostics (seconds: numba, pxr, Embree), a
    SIGINT meanwhile held (:func:`~usdrad.cli.parser.interrupts_held`)."""
    with interrupts_held():
        from ..usd import diagnostics

        args.load()
    return diagnostics


def _run(args, diagnostics) -> int:
    """Run a command with USD's own diagnostics held back, so that a failure is one line.

    After a success they are shown as warnings (unless ``--quiet``); ``USDRAD_DEBUG=1``
    lets USD print them as it goes."""
    if os.environ.get("USDRAD_DEBUG"):
        rc = int(args.func(args) or 0)
        raise_if_interrupted()
        return rc
    with diagnostics.held() as notes:
        rc = int(args.func(args) or 0)
    raise_if_interrupted()   # a signal USD swallowed still counts
    if not getattr(args, "quiet", False):
        for note in notes:
            print(f"usdrad: warning: USD: {note}", file=sys.stderr)
    return rc


class _Pipe:
    """A text stream whose reader may leave: once a write meets a closed pipe (``usdrad bake
    ... 2>&1 | head -c 0``), later writes are dropped and the command goes on to its end
    (its outputs are files, not this text). The file descriptor is pointed at /dev/null so
    that the interpreter's own flush at exit meets no broken pipe either."""

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _broke(self) -> None:
        self.broken = True
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)
        except (OSError, ValueError, AttributeError):
            pass

    def write(self, text):
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._broke()
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._broke()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv=None, *, restore_signals: bool = True) -> int:
    """Run one command; returns its exit status.

    ``restore_signals=False`` (the ``usdrad`` executable) leaves SIGINT and SIGTERM ignored
    afterwards instead of restoring the previous handlers: the command is over, and a
    signal while the interpreter shuts down must not turn a success into a failure."""
    note_signal(None)
    previous = {}
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Pipe(sys.stdout), _Pipe(sys.stderr)
    try:
        with starting():        # before the command's handlers: a SIGINT here is "starting"
            parser = build_parser()
            argv = list(sys.argv[1:] if argv is None else argv)
            args = parser.parse_args(joined_negatives(argv, _numeric_options(parser)))
            diagnostics = load(args)
        previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        rc = _run(args, diagnostics)
        late = pending_signal()
        if late is not None and finished():
            print(f"usdrad: {_name(late)} came after {', '.join(committed())} was complete "
                  "and in place; nothing was lost", file=sys.stderr)
        return rc
    except UsdradError as exc:
        print(f"usdrad: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print("usdrad: error: out of memory (the address-space limit or the machine's memory "
              "is too small for this request; lower --level or --samples)", file=sys.stderr)
        return 2
    except BakeInterrupted as exc:
        if finished():     # the signal came after the outputs were in place: a success
            print(f"usdrad: {_name(exc.signum)} came after {', '.join(committed())} was "
                  "complete and in place; nothing was lost", file=sys.stderr)
            return 0
        done = committed()
        print(f"usdrad: interrupted by {_name(exc.signum)}; " + (
            f"wrote only {', '.join(done)}, nothing else" if done else
            "nothing written, previous output left intact"), file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:      # a pipe other than stdout and stderr: quietly
        return 0 if finished() else 1
    except Exception as exc:  # noqa: BLE001 - an internal error, not the user's
        if os.environ.get("USDRAD_DEBUG"):
            raise
        print(f"usdrad: internal error: {type(exc).__name__}: {exc} "
              "(set USDRAD_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
    finally:
        sys.stdout, sys.stderr = streams
        for s, handler in previous.items():   # main() may run inside a longer-lived process
            signal.signal(s, handler if restore_signals else signal.SIG_IGN)
        note_signal(None)


def entry() -> int:
    """The ``usdrad`` executable (and ``python -m usdrad``, ``python -m usdrad.cli``)."""
    return main(restore_signals=False)


if __name__ == "__main__":
    sys.exit(entry())
