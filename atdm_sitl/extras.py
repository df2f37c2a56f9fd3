"""The optional dependency groups (``pyproject.toml``'s extras) and the check a feature makes for one.

The core install flies: the plant, the HIL bridge, the embedded autopilot and the CLI. Recordings,
the CAN buses, MAVSDK missions, plots and the compiled kernels are extras; a command that needs a
missing one fails with :class:`~atdm_sitl.errors.MissingExtraError` (exit code 2), which names the
extra to install. :data:`EXTRA_OF_MODULE` is also what the CLI uses to recognise an import that
failed deeper down as a missing extra rather than a bug.
"""

from __future__ import annotations

import importlib

from atdm_sitl.errors import MissingExtraError

#: Top-level module -> the extra that installs it (pyproject.toml [project.optional-dependencies]).
EXTRA_OF_MODULE: dict[str, str] = {
    "rerun": "record",
    "rerun_cli": "record",
    "can": "can",
    "isotp": "can",
    "dynamixel_sdk": "can",
    "mavsdk": "missions",
    "matplotlib": "plots",
    "numba": "fast",
    "llvmlite": "fast",
    "fastcrc": "fast",
    "pyarrow": "campaign",
    "ray": "ray",
}


def require_extra(extra: str, module: str, needed_for: str) -> None:
    """Import ``module`` (a top-level package of ``extra``) or raise :class:`MissingExtraError` saying
    that ``needed_for`` (a command or option, as the user typed it) needs ``extra``."""
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(extra, module, needed_for) from exc


def missing_extra(exc: ImportError, needed_for: str) -> MissingExtraError | None:
    """The :class:`MissingExtraError` for an import of an extra's module that failed, else None
    (an ImportError of anything else is a broken install or a bug, not the user's to fix)."""
    name = getattr(exc, "name", None) or ""
    top = name.partition(".")[0]
    extra = EXTRA_OF_MODULE.get(top)
    return None if extra is None else MissingExtraError(extra, top, needed_for)
