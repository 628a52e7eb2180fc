"""usdrad: a USD-native Monte Carlo radiosity baker.

``usdrad.bake(stage)`` reads a stage, meshes every surface as a quadtree in its (u,v)
domain, estimates radiosity by path tracing with Embree, projects it onto a basis by
integrating against the duals, and writes a delta layer of ``primvars:radiosity``.
"""

import os as _os
import sys as _sys
import tempfile as _tempfile

from .errors import UsdradError, starting


def _writable_tree(root: str) -> bool:
    """Whether numba can cache beside the sources: every package directory (or its
    ``__pycache__``, where one exists) is writable."""
    for d, subs, _ in _os.walk(root):
        subs[:] = [s for s in subs if s != "__pycache__" and not s.startswith(".")]
        cache = _os.path.join(d, "__pycache__")
        if not _os.access(cache if _os.path.isdir(cache) else d, _os.W_OK):
            return False
    return True


def _numba_cache_dir() -> None:
    """Numba caches compiled kernels beside the package; where that is not writable (a
    system or shared install, another user) it finds no other place and every command
    fails at import ("cannot cache function ...: no locator available"). Point it at the
    user's cache directory, else a private temporary one."""
    if _os.environ.get("NUMBA_CACHE_DIR") or _writable_tree(_os.path.dirname(__file__)):
        return
    home = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"),
                                                              ".cache")
    uid = _os.getuid() if hasattr(_os, "getuid") else 0
    for d in (_os.path.join(home, "usdrad", "numba"),
              _os.path.join(_tempfile.gettempdir(), f"usdrad-numba-{uid}")):
        try:
            _os.makedirs(d, mode=0o700, exist_ok=True)
            st = _os.stat(d)
        except OSError:
            continue
        if _os.access(d, _os.W_OK) and (not hasattr(st, "st_uid") or st.st_uid == uid):
            _os.environ["NUMBA_CACHE_DIR"] = d
            config = _sys.modules.get("numba.core.config")
            if config is not None:       # numba was imported first: it read the environment
                config.CACHE_DIR = d
            return


_numba_cache_dir()

with starting():
    from .bake import BakeResult, bake
    from .settings import BakeSettings
    from .version import VERSION as __version__

__all__ = ["BakeResult", "BakeSettings", "UsdradError", "__version__", "bake"]
