"""Per-prim bake settings: the codeless ``RadiosityAPI`` schema in ``schemas/`` (pxr edge).

:func:`register` makes the schema known to USD (``Plug.Registry().RegisterPlugins``) before
any stage is opened; :func:`prim_settings` reads the settings whether or not the schema is
registered, from attributes named ``usdrad:*`` on the prim or its nearest ancestor.
"""

from __future__ import annotations

import os

API_NAME = "RadiosityAPI"
ATTRS = {
    "usdrad:bake": "bake",
    "usdrad:basis": "basis",
    "usdrad:minLevel": "min_level",
    "usdrad:maxLevel": "max_level",
    "usdrad:tolerance": "tolerance",
    "usdrad:samples": "samples",
}
_registered: bool | None = None


def schema_dir() -> str | None:
    """The folder holding plugInfo.json: ``schemas/`` beside the package (source or editable
    install) or ``usdrad/schemas`` when packaged."""
    here = os.path.dirname(os.path.abspath(__file__))
    for d in (os.path.join(os.path.dirname(here), "schemas"), os.path.join(here, "schemas")):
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
            from pxr import Plug

            Plug.Registry().RegisterPlugins(d)
            _registered = True
    return _registered


def _is_unset(key: str, value) -> bool:
    return value is None or (key != "bake" and (value == "" or value == -1))


def prim_settings(prim) -> dict:
    """Authored settings for a mesh prim, nearest opinion first up the namespace.

    Returns a dict with any of ``bake`` (bool), ``basis`` (str), ``min_level``, ``max_level``,
    ``samples`` (int), ``tolerance`` (float); absent keys defer to the command line.
    """
    out: dict = {}
    p = prim
    while p and not p.IsPseudoRoot():
        for attr_name, key in ATTRS.items():
            if key in out:
                continue
            a = p.GetAttribute(attr_name)
            if a and a.HasAuthoredValue():
                v = a.Get()
                if not _is_unset(key, v):
                    out[key] = v if key in ("bake", "basis") else (
                        float(v) if key == "tolerance" else int(v))
        p = p.GetParent()
    if "basis" in out:
        out["basis"] = str(out["basis"])
    return out
