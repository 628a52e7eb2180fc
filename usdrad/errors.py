"""User-facing errors: one line naming the file and prim, no traceback; and the signal state
of a command (a signal stops it until its outputs are committed, and changes nothing after)."""

from __future__ import annotations

from contextlib import contextmanager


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
#: Depth of :func:`signals_deferred` blocks: while > 0 a signal is noted, not raised.
_deferred = 0
#: Depth of :func:`intermediate_outputs` blocks: outputs committed inside are not the
#: command's last word (``usdrad report --save-reference``).
_intermediate = 0
#: Outputs moved into place by this command (:func:`note_committed`).
_committed: list[str] = []
#: Whether the command's own outputs are in place: it has done what it was asked, and a
#: late signal no longer stops it.
_done = False


def note_signal(signum: int | None) -> None:
    """Remember a signal (None forgets it, and every committed output with it: a new command
    starts). The handler also raises BakeInterrupted at once, but an exception raised inside
    Python code that USD's C++ calls (it imports its Python modules lazily) is turned into a
    USD error and lost; the note survives that."""
    global _pending, _done
    _pending = signum
    if signum is None:
        _committed.clear()
        _done = False


def on_signal(signum: int) -> None:
    """What a SIGINT/SIGTERM handler does: note the signal, and stop the command with
    BakeInterrupted unless its outputs are being (or have been) moved into place."""
    note_signal(signum)
    if _deferred == 0 and not _done:
        raise BakeInterrupted(signum)


@contextmanager
def signals_deferred():
    """A block that a signal does not cut short: it is noted and acted on by the next
    :func:`raise_if_interrupted` (a block that commits outputs calls none after them)."""
    global _deferred
    _deferred += 1
    try:
        yield
    finally:
        _deferred -= 1


@contextmanager
def intermediate_outputs():
    """Outputs committed inside this block are on the way, not the command's result: a
    signal after them still stops the command (and the message names them)."""
    global _intermediate
    _intermediate += 1
    try:
        yield
    finally:
        _intermediate -= 1


def note_committed(paths) -> None:
    """Record outputs that are now complete and in place."""
    global _done
    _committed.extend(str(p) for p in paths)
    if _intermediate == 0 and _committed:
        _done = True


def committed() -> list[str]:
    """Outputs this command has moved into place (see :func:`note_committed`)."""
    return list(_committed)


def finished() -> bool:
    """Whether the command's own outputs are in place (a signal now changes nothing)."""
    return _done


def pending_signal() -> int | None:
    return _pending


def raise_if_interrupted() -> None:
    """Raise BakeInterrupted if a signal came in, e.g. before the output is renamed; once
    the command's outputs are in place a signal is only remembered (it has succeeded)."""
    if _pending is not None and not _done:
        raise BakeInterrupted(_pending)


def is_command() -> bool:
    """Whether this process is the ``usdrad`` command (``usdrad``, ``python -m usdrad``,
    ``python -m usdrad.cli``) rather than a program that imports the package.

    While ``python -m`` locates its module (and so imports usdrad), ``sys.argv[0]`` is
    ``"-m"``; the installed script is named ``usdrad``."""
    import os
    import sys

    argv0 = sys.argv[0] if sys.argv else ""
    if argv0 == "-m":                    # which module? (the interpreter's own arguments)
        orig = list(getattr(sys, "orig_argv", []))
        mods = [orig[i + 1] for i, a in enumerate(orig[:-1]) if a == "-m"]
        return not orig or (bool(mods) and mods[0] in ("usdrad", "usdrad.cli"))
    return os.path.basename(argv0) == "usdrad" or \
        argv0.replace(os.sep, "/").endswith(("usdrad/__main__.py", "usdrad/cli/__main__.py"))


#: Least address space (bytes) in which usdrad's libraries load and bake a small stage:
#: under ``ulimit -v`` 1.9 GiB USD and Embree abort or crash (a segmentation fault in
#: Sdf.Layer.FindOrOpen at 1.5 GB) instead of failing cleanly; 2.4 GiB bakes (2 cores).
MIN_ADDRESS_SPACE = 9 << 28


def address_space_limit() -> int | None:
    """The soft address-space limit (``ulimit -v``) in bytes, None when unlimited."""
    try:
        import resource
    except ImportError:      # not POSIX
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    return None if soft == resource.RLIM_INFINITY or soft < 0 else int(soft)


def _out_of_memory(detail: str) -> None:
    import sys

    print(f"usdrad: error: out of memory: {detail}", file=sys.stderr)
    raise SystemExit(2) from None


@contextmanager
def starting():
    """The command's imports (numba, pxr, embreex: seconds): a SIGINT there ends the command
    with one line and exit 130, a MemoryError (an address-space limit) with one line and
    exit 2, instead of a traceback from inside a library. A program that imports usdrad
    gets the exceptions as they are."""
    import sys

    limit = address_space_limit() if is_command() else None
    if limit is not None and limit < MIN_ADDRESS_SPACE:
        _out_of_memory(f"the address-space limit (ulimit -v) is {limit / 2**30:.2f} GiB; "
                       f"usdrad's libraries (USD, Embree, LLVM) need at least "
                       f"{MIN_ADDRESS_SPACE / 2**30:.2f} GiB to load and bake; raise it")
    try:
        yield
    except KeyboardInterrupt:
        if not is_command():
            raise
        print("usdrad: interrupted by SIGINT while starting; nothing written",
              file=sys.stderr)
        raise SystemExit(130) from None
    except MemoryError:
        if not is_command():
            raise
        _out_of_memory("while loading usdrad's libraries (the address-space limit, ulimit -v, "
                       "or the machine's memory is too small)")
    except (ImportError, OSError) as exc:
        # a library that cannot be mapped under an address-space limit fails to load
        text = str(exc).lower()
        if not is_command() or address_space_limit() is None or not any(
                w in text for w in ("memory", "map", "shared object", "allocat")):
            raise
        _out_of_memory(f"a library did not load under the address-space limit (ulimit -v "
                       f"{address_space_limit() / 2**30:.2f} GiB): {type(exc).__name__}: "
                       f"{str(exc).splitlines()[0][:200] if str(exc) else ''}")
