"""Opening stages: every way a file can fail to open or compose becomes one clear line."""

from __future__ import annotations

import os
import re

from pxr import Sdf, Tf, Usd

from ..errors import UsdradError
from .schema import register as register_schema


def open_stage(path: str):
    """Open a stage read-only, turning every way it can fail into one clear line."""
    register_schema()

    if not os.path.exists(path):
        raise UsdradError("no such file", file=path)
    if os.path.isdir(path):
        raise UsdradError("is a directory, not a USD file", file=path)
    if not os.access(path, os.R_OK):
        raise UsdradError("file is not readable (permission denied)", file=path)
    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException as exc:
        msg, prim = tf_message(exc, path)
        raise UsdradError(f"cannot parse USD: {msg}", file=path, prim=prim) from None
    if layer is None:
        raise UsdradError("cannot open as a USD layer", file=path)
    try:
        stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        msg, prim = tf_message(exc, path)
        raise UsdradError(f"cannot compose stage: {msg}", file=path, prim=prim) from None
    return stage


def tf_message(exc: Exception, path: str) -> tuple[str, str | None]:
    """(message, prim) from a Tf.ErrorException: the first error's commentary without C++
    namespaces or the file's own path, and the prim it names, if any."""
    text = str(exc).strip()
    m = re.search(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*(?:Error in|$)", text,
                  re.S)
    msg = (m.group(1) if m else text.splitlines()[0] if text else type(exc).__name__).strip()
    msg = re.sub(r"pxrInternal_v\w+?__pxrReserved__::", "", msg)
    for p in (os.path.abspath(path), path):
        msg = msg.replace(p + ":", "line ", 1) if msg.startswith(p + ":") else msg
    msg = re.sub(r"^line (\d+):(\d+): ", r"line \1, column \2: ", msg)
    prim = re.search(r"in <(/[^>.]*)", msg)
    return " ".join(msg.split())[:300], prim.group(1) if prim else None
