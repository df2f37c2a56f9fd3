"""Where numba caches the package's kernels (atdm_sitl._numba_cache): under the user's cache directory,
never beside the sources, unless NUMBA_CACHE_DIR says otherwise. Real subprocesses, real numba."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import atdm_sitl

SOURCES = Path(atdm_sitl.__file__).parent

# Compiles (or loads) a plant kernel, then prints numba's cache directory.
_CALL_KERNELS = """
{prelude}
import numpy as np
from atdm_sitl.plant.step_kernel import lag_thrusts_n

out = np.empty((3, 2))
lag_thrusts_n(np.zeros(2), np.ones(2), 0.1, 0.05, 1.0, out)
assert out[-1, 0] > 0.0
import numba.core.config
print(numba.core.config.CACHE_DIR)
"""


def _cache_files(root: Path) -> dict[Path, int]:
    """numba's index and data files under root, with their modification times."""
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.suffix in (".nbi", ".nbc")}


def _run(tmp_path: Path, env_extra: dict[str, str], prelude: str = "") -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(env_extra)
    out = subprocess.run(
        [sys.executable, "-c", _CALL_KERNELS.format(prelude=prelude)],
        env=env,
        cwd=tmp_path,  # `python -c` puts the working directory first on sys.path: not the checkout
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize("numba_first", [False, True], ids=["package-first", "numba-imported-first"])
def test_kernels_are_cached_under_xdg_cache_home_and_not_beside_the_sources(tmp_path, numba_first):
    before = _cache_files(SOURCES)
    xdg = tmp_path / "xdg"
    cache_dir = _run(tmp_path, {"XDG_CACHE_HOME": str(xdg)}, "import numba" if numba_first else "")
    assert Path(cache_dir) == xdg / "atdm-sitl" / "numba"
    written = _cache_files(xdg)
    assert any(p.suffix == ".nbi" for p in written) and any(p.suffix == ".nbc" for p in written)
    assert any(p.name.startswith("step_kernel.lag_thrusts_n") for p in written)
    assert _cache_files(SOURCES) == before  # nothing new or rewritten next to the sources


def test_an_explicit_numba_cache_dir_is_left_as_the_user_set_it(tmp_path):
    before = _cache_files(SOURCES)
    mine, xdg = tmp_path / "mine", tmp_path / "xdg"
    cache_dir = _run(tmp_path, {"NUMBA_CACHE_DIR": str(mine), "XDG_CACHE_HOME": str(xdg)})
    assert Path(cache_dir) == mine
    assert _cache_files(mine) and not xdg.exists()
    assert _cache_files(SOURCES) == before
