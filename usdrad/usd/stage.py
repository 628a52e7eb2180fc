"""Opening stages: every way a file can fail to open or compose becomes one clear line.

Also what a stage is made of: the files of every layer it uses (an output must never be one
of them) and its composition errors (missing sublayers, references and payloads, cycles),
each named by the input file, the prim and the asset.

An arc to an existing file that usd-core has no file-format plugin for (``.mtlx``, ``.abc``,
``.obj``, ...) is not a missing asset: ``.mtlx`` documents are composed by
:mod:`usdrad.usd.mtlx` when the stage is opened, every other one is a warning naming the file
and the plugin it needs (:func:`composition_warnings`), once per file.
"""

from __future__ import annotations

import os
import re

from pxr import Pcp, Sdf, Tf, Usd

from ..errors import UsdradError
from ..files import check_name
from . import mtlx
from .schema import register as register_schema


def _check_path(path: str) -> None:
    check_name(path)
    if path.endswith(("/", os.sep)) and os.path.isfile(path.rstrip("/" + os.sep)):
        raise UsdradError("names a file but ends in '/'; drop the slash", file=path)
    if not os.path.exists(path):
        raise UsdradError("no such file", file=path)
    if os.path.isdir(path):
        raise UsdradError("is a directory, not a USD file", file=path)
    if not os.access(path, os.R_OK):
        raise UsdradError("file is not readable (permission denied)", file=path)


def open_layer(path: str, metadata_only: bool = False, fresh: bool = False):
    """The layer at ``path`` alone (no composition), or one clear UsdradError.

    ``metadata_only`` reads the layer's metadata alone (``customLayerData``, stage metadata,
    sublayers): cheap for a big layer. ``fresh`` reloads the registry's copy if the file
    changed since it was opened (a layer rewritten in the same process)."""
    _check_path(path)
    try:
        if metadata_only:
            layer = Sdf.Layer.OpenAsAnonymous(path, True)
        else:
            layer = Sdf.Layer.FindOrOpen(path)
            if layer is not None and fresh:
                layer.Reload()
    except Tf.ErrorException as exc:
        msg, prim = tf_message(exc, path)
        raise UsdradError(f"cannot parse USD: {msg}", file=path, prim=prim) from None
    if layer is None:
        raise UsdradError("cannot open as a USD layer", file=path)
    return layer


def open_stage(path: str):
    """Open a stage read-only, turning every way it can fail into one clear line.

    The MaterialX documents its arcs reference are composed into the stage's session layer
    (:func:`usdrad.usd.mtlx.compose`)."""
    register_schema()
    layer = open_layer(path)
    try:
        stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
        mtlx.compose(stage)
    except Tf.ErrorException as exc:
        msg, prim = tf_message(exc, path)
        raise UsdradError(f"cannot compose stage: {msg}", file=path, prim=prim) from None
    return stage


#: Parser internals USD puts in its messages: C++ namespaces, PEGTL grammar rules.
_INTERNAL = re.compile(r"pxrInternal_v\w*?__pxrReserved__\w*::|\b\w+::")


def _commentary(exc: Exception) -> str:
    """The first Tf error's own words (no C++ function or source file), or the text."""
    for err in getattr(exc, "args", ()):
        text = getattr(err, "commentary", None)
        if isinstance(text, str) and text.strip():
            return text
    text = str(exc).strip()
    m = re.search(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*(?:Error in|$)", text,
                  re.S)
    return m.group(1) if m else ""


def tf_message(exc: Exception, path: str) -> tuple[str, str | None]:
    """(message, prim) from a Tf.ErrorException: the first error's commentary without C++
    namespaces, grammar rules or the file's own path, and the prim it names, if any."""
    msg = _commentary(exc).strip()
    for p in (os.path.abspath(path), path):
        if msg.startswith(p + ":"):
            msg = "line " + msg[len(p) + 1:]
            break
    msg = re.sub(r"^line (\d+):(\d+): ", r"line \1, column \2: ", msg)
    # "parse error matching <grammar rule> at '...'": the rule is the parser's, not the user's
    msg = re.sub(r"parse error matching .*? at '", "parse error at '", msg, flags=re.S)
    if "parse error matching" in msg:
        msg = msg[:msg.index("parse error matching")] + "parse error"
    msg = _INTERNAL.sub("", msg)
    msg = msg.replace(f"@{os.path.abspath(path)}@", "the file").replace(
        f"<{os.path.abspath(path)}>", "the file")
    msg = " ".join(msg.split()).replace(" at '' in ", " at the end of the file in ")
    if not msg.strip(" '\""):
        msg = "the file is truncated or corrupt"
    prim = re.search(r"in <(/[^>.]+)", msg)   # not the pseudo-root </>
    return msg[:300], prim.group(1) if prim else None


# --------------------------------------------------------------------------- what a stage uses

def _file_of(layer) -> str | None:
    """The file on disk behind a layer (the package for a layer inside a .usdz)."""
    if layer.anonymous:
        return None
    real = layer.realPath or ""
    if not real:
        return None
    outer, _ = _split_package(real)
    return os.path.realpath(outer)


def _split_package(path: str) -> tuple[str, str]:
    """``pkg.usdz[inner.usdc]`` -> (``pkg.usdz``, ``inner.usdc``); plain paths unchanged."""
    m = re.fullmatch(r"(.*?)\[(.*)\]", path)
    return (m.group(1), m.group(2)) if m else (path, "")


def layer_files(stage) -> list[str]:
    """Real paths of every file a stage's composition reads: root layer, sublayers,
    references, payloads (loaded), value clips, packages."""
    out = []
    for layer in stage.GetUsedLayers():
        f = _file_of(layer)
        if f and f not in out:
            out.append(f)
    return out


# --------------------------------------------------------------------------- composition

_LAYER_STACK = re.compile(r"@[^@]*@(?:,@anon:[^@]*@)+")


def _clean_pcp(text: str, path: str) -> str:
    text = _LAYER_STACK.sub("", text)
    text = re.sub(r"@anon:[^@]*@", "", text)
    return " ".join(text.replace("\n", " ").split()).rstrip(" .")


#: What each format usd-core cannot read needs (a file-format plugin of OpenUSD or others).
PLUGINS = {
    ".mtlx": "OpenUSD's UsdMtlx plugin", ".abc": "OpenUSD's usdAbc (Alembic) plugin",
    ".obj": "an OBJ file-format plugin (OpenUSD's usdObj example or Adobe's USD-Fileformat-"
            "plugins)", ".drc": "OpenUSD's usdDraco plugin",
    ".vdb": "an OpenVDB file-format plugin", ".fbx": "an FBX file-format plugin",
    ".gltf": "a glTF file-format plugin (Adobe's USD-Fileformat-plugins)",
    ".glb": "a glTF file-format plugin (Adobe's USD-Fileformat-plugins)",
    ".ply": "a PLY file-format plugin (Adobe's USD-Fileformat-plugins)",
    ".stl": "an STL file-format plugin (Adobe's USD-Fileformat-plugins)",
}
_NO_FORMAT = re.compile(r"Could not (?:open asset|load sublayer) @(?P<file>[^@]+)@ .*?"
                        r"Cannot determine file format for @", re.S)


def unsupported_format(error) -> str | None:
    """The file of a composition error that only says usd-core has no file-format plugin
    for an existing file (None for any other error, a missing file included)."""
    if not isinstance(error, (Pcp.ErrorInvalidAssetPath, Pcp.ErrorInvalidSublayerPath)):
        return None
    m = _NO_FORMAT.search(str(error))
    if not m:
        return None
    file = m.group("file")
    return file if os.path.isfile(file) else None


def composition_warnings(stage, path: str) -> list[tuple[str, str]]:
    """(prim, message) of the composition problems that are warnings, not errors: arcs to
    files usd-core has no plugin for (once per file, with the count of its arcs), and what
    reading the stage's MaterialX documents said."""
    arcs: dict[str, list[str]] = {}
    for e in stage.GetCompositionErrors():
        file = unsupported_format(e)
        if file is None or file.lower().endswith(".mtlx"):   # .mtlx: mtlx.notes says it
            continue
        site = getattr(e, "rootSite", None)
        prim = str(site.path) if site is not None else "/"
        arcs.setdefault(file, [])
        if prim not in arcs[file]:
            arcs[file].append(prim)
    out = []
    for file, prims in arcs.items():
        ext = os.path.splitext(file)[1].lower()
        need = PLUGINS.get(ext, f"a file-format plugin for {ext or 'its'} files")
        more = f" (and {len(prims) - 1} more arcs to it)" if len(prims) > 1 else ""
        what = "as a sublayer" if prims[0] == "/" else "(the reference or payload to it)"
        out.append((prims[0], f"{file}: usd-core has no file-format plugin for {ext or 'this'} "
                    f"files (it needs {need}); not composed {what}{more}"))
    return out + mtlx.notes(stage)


def composition_errors(stage, path: str) -> list[UsdradError]:
    """Every composition error of a stage as a UsdradError naming the input file, the prim
    and, for a missing asset, the asset and the arc that asked for it (arcs to files usd-core
    has no plugin for are warnings: :func:`composition_warnings`)."""
    out = []
    seen = set()
    for e in stage.GetCompositionErrors():
        if unsupported_format(e) is not None:
            continue
        site = getattr(e, "rootSite", None)
        prim = str(site.path) if site is not None and site.path != Sdf.Path.absoluteRootPath \
            else None
        text = _clean_pcp(str(e), path)
        if isinstance(e, Pcp.ErrorArcCycle):
            text = "composition cycle: " + re.sub(r"^Cycle detected:\s*", "", text)
        elif isinstance(e, Pcp.ErrorSublayerCycle):
            text = "sublayer cycle: " + text
        elif isinstance(e, (Pcp.ErrorInvalidAssetPath, Pcp.ErrorInvalidSublayerPath)):
            text = "missing or unreadable asset: " + text
        key = (prim, text)
        if key not in seen:
            seen.add(key)
            out.append(UsdradError(text, file=path, prim=prim))
    # USD reports them in the order its threads composed the prims: sort, so the same stage
    # always names the same first error
    return sorted(out, key=lambda e: (e.prim or "", e.message))


def check_composition(stage, path: str) -> None:
    """Raise the first composition error of a stage (with a count of the others)."""
    errors = composition_errors(stage, path)
    if errors:
        first = errors[0]
        more = f" (and {len(errors) - 1} more composition errors)" if len(errors) > 1 else ""
        raise UsdradError(first.message + more, file=first.file, prim=first.prim)
