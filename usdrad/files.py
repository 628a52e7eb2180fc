"""Files a command reads and writes: content hashes, and outputs written beside their place
under short temporary names and moved into place together.

A temporary file is named ``.usdrad-HOST-PID-RANDOM.EXT`` (about 30 characters, whatever
the output's name, so a legal 255-byte output name stays legal): ``HOST`` is a short hash of
the machine's name and ``PID`` the writing process. A process killed before its rename
(SIGKILL, a power cut) leaves one behind; the next command that writes into that directory
removes those of this machine whose process is gone, owned by the same user (and the
sibling files USD itself writes through, ``.usdrad-HOST-PID-RANDOM.XXXXXX``). Nothing else
is ever removed.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
import socket
import stat

from .errors import UsdradError, note_committed, raise_if_interrupted, signals_deferred

TEMP_PREFIX = ".usdrad-"
_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]
_TEMP = re.compile(r"\.usdrad-([0-9a-f]{6})-(\d+)-([0-9a-z]{6})(\.[0-9A-Za-z]{1,6})$")


def file_hash(path: str) -> str:
    """SHA-256 of a file's bytes, hex."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def path_arg(value, name: str, optional: bool = False) -> str | None:
    """A path argument of the Python API as ``str``: a ``str`` or an ``os.PathLike``
    (``pathlib.Path``); None where ``optional``. Anything else is a TypeError naming the
    argument (bytes too: USD takes text paths)."""
    if value is None and optional:
        return None
    if isinstance(value, os.PathLike) and not isinstance(value, (bytes, bytearray)):
        value = os.fspath(value)
    if not isinstance(value, str):
        wanted = "a path (str or os.PathLike)" + (" or None" if optional else "")
        raise TypeError(f"{name} must be {wanted}, not {type(value).__name__}")
    return value


def check_name(path: str) -> None:
    """Refuse a path with a control character (a newline pasted into a name): USD's
    resolver and the layer formats cannot hold one."""
    bad = next((c for c in path if ord(c) < 32 or ord(c) == 127), None)
    if bad is not None:
        raise UsdradError(f"the path contains a control character ({bad!r}); rename the file "
                          "or quote the name without it", file=path.encode("unicode_escape")
                          .decode("ascii"))


def check_output(path: str) -> str:
    """Refuse, before any work, an output that cannot be written: a directory, a name too
    long for its file system, a missing or read-only directory, a control character in the
    name. Returns the directory."""
    check_name(path)
    if path.endswith(os.sep) or os.path.isdir(path):
        raise UsdradError("is a directory; name the file to write", file=path)
    d = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(d):
        raise UsdradError("output directory does not exist", file=path)
    if not os.access(d, os.W_OK):
        raise UsdradError("output directory is not writable", file=path)
    try:
        limit = os.pathconf(d, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        limit = 255
    if len(os.fsencode(os.path.basename(path))) > limit:
        raise UsdradError(f"file name is longer than the {limit} bytes its file system allows",
                          file=path)
    return d


def _identity(path: str):
    """(device, inode) of an existing file, else None."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def check_not_input(output: str, layers, assets, stage: str, what: str = "output",
                    missing=()) -> None:
    """Refuse ``output`` when it is one of the files a stage reads, by any name: the same
    real path (``..``, symbolic links) or the same file (hard links).

    ``layers`` and ``assets`` are real paths (:func:`usdrad.usd.inputs.stage_inputs`): USD
    layers (sublayers, references, payloads, every variant's, clips) and other files
    (textures, light textures, IES profiles, MaterialX documents); ``missing``: files the
    stage names that do not exist (an output there would become one of its inputs)."""
    real = os.path.realpath(output)
    ident = _identity(output)
    for group, phrase in ((layers, f"would overwrite a layer that {stage} uses (a sublayer, "
                                   "reference, payload, variant or clip)"),
                          (assets, f"would overwrite a file that {stage} reads (a texture, "
                                   "light texture, IES profile or other asset)"),
                          (missing, f"would become a file that {stage} names but cannot find "
                                    "(written there, the stage would read it)")):
        for f in group:
            if f == real or (ident is not None and _identity(f) == ident):
                raise UsdradError(f"{what} {phrase}", file=output)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True          # someone else's live process (or a pid we cannot ask about)
    return True


def stale_temporaries(directory: str) -> list[str]:
    """Temporary files of earlier usdrad processes on this machine that are gone: paths."""
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    out = []
    uid = os.getuid() if hasattr(os, "getuid") else None
    for name in names:
        m = _TEMP.fullmatch(name)
        if m is None or m.group(1) != _HOST or int(m.group(2)) == os.getpid():
            continue
        path = os.path.join(directory, name)
        try:
            st = os.lstat(path)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode) or (uid is not None and st.st_uid != uid):
            continue
        if not _alive(int(m.group(2))):
            out.append(path)
    return out


def remove_stale_temporaries(directory: str) -> list[str]:
    """Remove :func:`stale_temporaries` of ``directory``; returns what was removed."""
    gone = []
    for path in stale_temporaries(directory):
        try:
            os.unlink(path)
            gone.append(path)
        except OSError:
            pass
    return gone


def temporary_beside(output: str) -> str:
    """Create an empty temporary file in ``output``'s directory with ``output``'s extension
    (formats are chosen by extension) and return its path; stale ones are removed first."""
    d = os.path.dirname(os.path.abspath(output))
    remove_stale_temporaries(d)
    ext = os.path.splitext(output)[1]
    if not re.fullmatch(r"\.[0-9A-Za-z]{1,6}", ext):   # formats go by extension; others need none
        ext = ".tmp"
    for _ in range(16):
        token = "".join(secrets.choice("0123456789abcdefghijklmnopqrstuvwxyz") for _ in range(6))
        path = os.path.join(d, f"{TEMP_PREFIX}{_HOST}-{os.getpid()}-{token}{ext}")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            continue
        except OSError as exc:
            raise UsdradError(f"cannot write in the output directory ({exc.strerror})",
                              file=output) from None
        os.close(fd)
        return path
    raise UsdradError("cannot create a temporary file in the output directory", file=output)


def _plain_permissions(path: str) -> None:
    """Temporary files are made 0600; give an output the permissions a new file gets."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def commit(pairs) -> list[str]:
    """Move finished temporary files into place: ``pairs`` of (temporary, output).

    A signal that came before is acted on first (nothing is moved); one that comes while
    the files move waits until they are all in place, and after that the command has
    succeeded. Returns the outputs. If a move fails, the ones already moved are named."""
    pairs = list(pairs)
    done: list[str] = []
    for tmp, _ in pairs:
        _plain_permissions(tmp)
    with signals_deferred():
        raise_if_interrupted()   # the last moment a signal can still stop the write
        for tmp, out in pairs:
            try:
                os.replace(tmp, out)
            except OSError as exc:
                note_committed(done)
                wrote = f"; written before it: {', '.join(done)}" if done else \
                    "; nothing written"
                raise UsdradError(f"cannot move the finished file into place "
                                  f"({exc.strerror}){wrote}", file=out) from None
            done.append(out)
        note_committed(done)
    return done


class Outputs:
    """A set of outputs written to temporaries and committed together.

    ``path = outs.temporary(final)`` gives the file to write for ``final``; ``outs.commit()``
    moves them all into place; leaving the ``with`` block without committing removes every
    temporary (the previous outputs stay as they were).
    """

    def __init__(self):
        self.pairs: list[tuple[str, str]] = []

    def __enter__(self) -> Outputs:
        return self

    def temporary(self, output: str) -> str:
        tmp = temporary_beside(output)
        self.pairs.append((tmp, output))
        return tmp

    def commit(self) -> list[str]:
        return commit(self.pairs)

    def __exit__(self, *exc) -> None:
        for tmp, _ in self.pairs:
            if os.path.exists(tmp):
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
