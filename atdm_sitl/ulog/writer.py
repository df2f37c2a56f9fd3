"""A ULog file writer: the encoders of :mod:`.format` into a buffer, the buffer into a file.

No clocks: every timestamp comes from the caller (simulation time in microseconds). The
definitions section is complete when the writer is made (all formats, info, parameters), so the
data section follows as the spec and pyulog require. Writes are batched: the buffer goes to the
file once it holds ``buffer_bytes`` (with an 'S' sync marker between batches, so a reader can resynchronise
after a damaged one) and on :meth:`flush`/:meth:`close`. A log cut short (the process
killed) ends in the middle of a batch, which a ULog reader must tolerate.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import BinaryIO

from atdm_sitl.ulog import format as uf

#: How much is buffered before a write: a few hundred samples, a few writes per simulated second.
DEFAULT_BUFFER_BYTES = 64 * 1024
_SYNC = uf.sync()


class ULogWriter:
    """One ULog file. ``formats``: every message type the log will carry. ``info``: 'I' key/values
    (str -> ``char[n]``, int -> ``int32_t``, float -> ``float``, or ``(type_name, value)``).
    ``info_multiple``: 'M' keys, each with its list of values. ``parameters``: the initial values
    ('P'; int -> ``int32_t``, float -> ``float``). ``default_parameters``: when given (even empty),
    the system defaults of the parameters whose value differs from their default ('Q') and the
    DEFAULT_PARAMETERS compat flag. ``target``: a path (opened, truncated, closed by :meth:`close`)
    or a binary stream (left open)."""

    def __init__(
        self,
        target: str | os.PathLike | BinaryIO,
        formats: Iterable[uf.MessageFormat],
        *,
        start_time_us: int = 0,
        info: Mapping[str, uf.InfoValue | tuple[str, uf.InfoValue]] | None = None,
        info_multiple: Mapping[str, Iterable[uf.InfoValue]] | None = None,
        parameters: Mapping[str, int | float] | None = None,
        default_parameters: Mapping[str, int | float] | None = None,
        buffer_bytes: int = DEFAULT_BUFFER_BYTES,
    ) -> None:
        self._formats = {f.name: f for f in formats}
        self._buffer_bytes = buffer_bytes
        buf = bytearray(uf.file_header(start_time_us))
        buf += uf.flag_bits(uf.COMPAT_DEFAULT_PARAMETERS if default_parameters is not None else 0)
        for fmt in self._formats.values():
            buf += uf.format_definition(fmt)
        for key, value in (info or {}).items():
            if isinstance(value, tuple):
                type_name, value = value
                buf += uf.info(key, value, type_name)
            else:
                buf += uf.info(key, value)
        for key, values in (info_multiple or {}).items():
            for value in values:
                buf += uf.info_multiple(key, value)
        for name, value in (parameters or {}).items():
            buf += uf.parameter(name, value)
        for name, value in (default_parameters or {}).items():
            buf += uf.default_parameter(name, value)
        self._buf = buf
        self._next_msg_id = 0
        self._batches = 0  # the first is the definitions section, where no sync marker belongs
        self.bytes_written = 0
        self._file: BinaryIO
        if isinstance(target, str | os.PathLike):
            self._file, self._owned = open(target, "wb"), True  # noqa: SIM115 (closed by close())
        else:
            self._file, self._owned = target, False
        self._closed = False
        self.flush()  # the definitions are on disk even if nothing is ever logged

    # ---- data section ----------------------------------------------------------------------------
    def subscribe(self, name: str, multi_id: int = 0) -> uf.DataEncoder:
        """Announce a subscription ('A') to one of the formats; returns its 'D' encoder."""
        fmt = self._formats.get(name)
        if fmt is None:
            raise KeyError(f"{name}: not among the formats this log was made with")
        encoder = uf.DataEncoder(fmt, self._next_msg_id, multi_id)
        self._next_msg_id += 1
        self.write(encoder.add_logged())
        return encoder

    def write(self, message: bytes) -> None:
        """Append one encoded data-section message (e.g. ``encoder.encode(...)``)."""
        buf = self._buf
        buf += message
        if len(buf) >= self._buffer_bytes:
            self.flush()

    def log(self, level: int, timestamp_us: int, text: str, tag: int | None = None) -> None:
        """A log string ('L', or 'C' with a tag)."""
        if tag is None:
            self.write(uf.log_message(level, timestamp_us, text))
        else:
            self.write(uf.tagged_log_message(level, tag, timestamp_us, text))

    def parameter(self, name: str, value: int | float) -> None:
        """A parameter's new value ('P' in the data section; readers date it by the last sample)."""
        self.write(uf.parameter(name, value))

    def flush(self) -> None:
        """Write the buffer (after a sync marker, from the second data batch on)."""
        if self._closed:
            return
        if self._buf:
            if self._batches > 1:
                self._file.write(_SYNC)
                self.bytes_written += len(_SYNC)
            self._file.write(self._buf)
            self.bytes_written += len(self._buf)
            self._batches += 1
            self._buf = bytearray()
        self._file.flush()

    def close(self) -> None:
        """Flush and close (a file the writer opened); closed even when the last write fails."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            if self._owned:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> ULogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
