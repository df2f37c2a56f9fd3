"""Option types shared by every command: finite numbers in range, and output paths that can be written.

click's ``FloatRange`` lets ``nan`` through (every comparison with NaN is false) and ``inf`` through an
open upper bound; ``click.Path`` checks existence, not whether an output can be created. A bad value
here is the user's to fix, so both fail as click's usage errors (one line, exit code 2) naming the
value or the path and the reason, before the command starts any work.
"""

from __future__ import annotations

import errno
import math
import os
import tempfile
from pathlib import Path

import click


class FiniteFloat(click.FloatRange):
    """A float that is finite and, when bounds are given, in range (``FiniteFloat(min=0, min_open=True)``)."""

    name = "finite float"

    def convert(self, value, param, ctx):
        rv = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return super().convert(rv, param, ctx)


#: Any finite float; for options without bounds.
FINITE = FiniteFloat()


def _reason(exc: OSError) -> str:
    return exc.strerror or errno.errorcode.get(exc.errno or 0, str(exc))


def check_writable_dir(path: Path) -> None:
    """Prove that ``path`` can be created (with its parents) and written into; OSError if not.

    Nothing is left behind: the probe is a temporary file in the nearest directory that exists (a
    permission check alone says yes to root everywhere, even in /proc)."""
    existing = path.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(existing))
    with tempfile.NamedTemporaryFile(dir=existing, prefix=".atdm-write-check-"):
        pass


def check_writable_file(path: Path) -> None:
    """Prove ``path`` can be written (its directory created), without touching an existing file."""
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    check_writable_dir(path.absolute().parent)
    if path.exists() and not os.access(path, os.W_OK):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))


class OutputPath(click.Path):
    """Where a command writes: a directory (``dir=True``) or a file, checked writable at parse time."""

    def __init__(self, *, dir: bool) -> None:
        super().__init__(file_okay=not dir, dir_okay=dir, path_type=Path)
        self._dir = dir

    def convert(self, value, param, ctx):
        path: Path = super().convert(value, param, ctx)  # type: ignore[assignment]  # path_type=Path above
        try:
            (check_writable_dir if self._dir else check_writable_file)(path)
        except OSError as exc:
            self.fail(f"cannot write {'into ' if self._dir else ''}{str(path)!r}: {_reason(exc)}", param, ctx)
        return path


OUTPUT_DIR = OutputPath(dir=True)
OUTPUT_FILE = OutputPath(dir=False)


class Speed(click.ParamType):
    """``--speed``: ``max`` (None: as fast as lockstep allows) or a finite factor of real time > 0."""

    name = "speed"
    _factor = FiniteFloat(min=0.0, min_open=True)

    def convert(self, value, param, ctx):
        if value is None or (isinstance(value, str) and value.strip().lower() == "max"):
            return None
        return self._factor.convert(value, param, ctx)


SPEED = Speed()


def output_dir_option(help: str, *, required: bool = False):
    """``-o/--output DIR`` into the command's ``out_dir`` (None when not given), checked writable."""
    return click.option("-o", "--output", "out_dir", type=OUTPUT_DIR, required=required, metavar="DIR", help=help)
