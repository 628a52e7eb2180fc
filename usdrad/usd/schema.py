"""Per-prim bake settings: the codeless ``RadiosityAPI`` schema in ``schemas/`` (pxr edge).

:func:`register` makes the schema known to USD (``Plug.Registry().RegisterPlugins``) before
any stage is opened; :func:`prim_settings` reads the settings whether or not the schema is
registered, from attributes named ``usdrad:*`` on the prim or its nearest ancestor.
"""

from __future__ import annotations

import importlib.util
import os

from pxr import Plug

from ..settings import PRIM_ATTRIBUTES

_registered: bool | None = None


def schema_dir() -> str | None:
    """The folder holding the schema's plugInfo.json: the package data ``usdrad.schemas``
    (``schemas/`` of the repository in an editable install, installed beside the code from a
    wheel), or None where it is missing."""
    spec = importlib.util.find_spec("usdrad.schemas")
    for d in (spec.submodule_search_locations or []) if spec else []:
        if os.path.isfile(os.path.join(d, "plugInfo.json")):
            return d
    return None


def register() -> bool:
    """Register the schema plugin once; False when it cannot be found (plain attributes work).

    ``USDRAD_NO_SCHEMA=1`` skips registration (to check the unregistered path)."""
    global _registered
    if _registered is None:
        d = None if os.environ.get("USDRAD_NO_SCHEMA") else schema_dir()
        if d is None:
            _registered = False
        else:
            Plug.Registry().RegisterPlugins(d)
            _registered = True
    return _registered


def _is_unset(attr: str, value) -> bool:
    """The schema's fallbacks ("" and -1) mean "defer to the command line"."""
    return value is None or (attr != "usdrad:bake" and (value == "" or value == -1))


def prim_settings(prim) -> dict:
    """Authored ``RadiosityAPI`` values of a mesh prim, nearest opinion first up the
    namespace: ``{"usdrad:samples": 64, ...}`` (checked by
    :meth:`usdrad.settings.BakeSettings.prim_overrides`); absent ones defer to the command
    line."""
    out: dict = {}
    p = prim
    while p and not p.IsPseudoRoot():
        for name in PRIM_ATTRIBUTES:
            if name in out:
                continue
            a = p.GetAttribute(name)
            if a and a.HasAuthoredValue():
                v = a.Get()
                if not _is_unset(name, v):
                    out[name] = str(v) if name == "usdrad:basis" else v
        p = p.GetParent()
    return out
