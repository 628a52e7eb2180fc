"""Command line: parses arguments and calls the importable API, nothing more.

One module per subcommand (:mod:`~usdrad.cli.bake`, :mod:`~usdrad.cli.compose`,
:mod:`~usdrad.cli.render`, :mod:`~usdrad.cli.report`, :mod:`~usdrad.cli.inspect`); this one
runs them.

Exit codes: 0 ok, 2 user error (one line, no traceback), 1 internal error,
130 / 143 interrupted by SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from ..errors import BakeInterrupted, UsdradError, note_signal, raise_if_interrupted
from ..usd import diagnostics
from ..version import VERSION
from . import bake, compose, inspect, render, report

SUBCOMMANDS = (bake, compose, render, report, inspect)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdrad", description="USD-native Monte Carlo radiosity baker.")
    parser.add_argument("--version", action="version", version=f"usdrad {VERSION}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for command in SUBCOMMANDS:
        command.register(sub)
    return parser


def _on_signal(signum, frame):
    note_signal(signum)
    raise BakeInterrupted(signum)


def _run(args) -> int:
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


def main(argv=None) -> int:
    note_signal(None)
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        args = build_parser().parse_args(argv)
        return _run(args)
    except UsdradError as exc:
        print(f"usdrad: error: {exc}", file=sys.stderr)
        return 2
    except BakeInterrupted as exc:
        name = "SIGINT" if exc.signum == signal.SIGINT else "SIGTERM"
        print(f"usdrad: interrupted by {name}; nothing written, previous output left intact",
              file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:
        return 1
    except Exception as exc:  # noqa: BLE001 - an internal error, not the user's
        if os.environ.get("USDRAD_DEBUG"):
            raise
        print(f"usdrad: internal error: {type(exc).__name__}: {exc} "
              "(set USDRAD_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
    finally:
        for s, handler in previous.items():   # main() may run inside a longer-lived process
            signal.signal(s, handler)
        note_signal(None)


if __name__ == "__main__":
    sys.exit(main())
