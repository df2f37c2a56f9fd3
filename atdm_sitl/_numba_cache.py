"""Where numba keeps the package's compiled kernels: the user's cache directory, not the source tree.

``@njit(cache=True)`` writes its machine code into ``__pycache__`` beside each source file by
default, so an install the user cannot write to (a system site-packages, a read-only image) compiles
every kernel again in every process. ``NUMBA_CACHE_DIR`` moves that cache, and numba reads it once,
when ``numba.core.config`` is first imported; so every module of the package that compiles with
numba imports this one before numba (``plant/step_kernel.py``, ``autopilot/control/kernel.py``,
``autopilot/estimation/kernel.py``).

The directory is the XDG one, ``$XDG_CACHE_HOME/atdm-sitl/numba`` or ``~/.cache/atdm-sitl/numba``;
a ``NUMBA_CACHE_DIR`` the user set is left as it is. Inside it numba files entries by a hash of
each source directory's path, so two checkouts never share (or overwrite) each other's.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any


def cache_dir() -> Path:
    """The package's numba cache directory under the user's cache home (XDG base directories)."""
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    # The XDG spec: a relative XDG_CACHE_HOME is invalid and is ignored.
    home = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"
    return home / "atdm-sitl" / "numba"


if not os.environ.get("NUMBA_CACHE_DIR"):
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir())
    # numba already imported (by the application, before this package): its configuration was read
    # without the variable, so tell it directly; it looks the directory up when a kernel is decorated.
    _config: Any = sys.modules.get("numba.core.config")  # a module of settings read as attributes
    if _config is not None and not _config.CACHE_DIR:
        _config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
