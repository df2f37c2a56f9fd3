"""Batched writing to a Rerun stream: rows buffered with their sim times, sent as columns.

One ``send_columns`` per entity covers every buffered row, so a recording costs per flush, not per
sample (``bench/bench_recording.py`` measures it).
"""

from __future__ import annotations

import numpy as np

from atdm_sitl.recording import blueprint as bp


class RowBlock:
    """Rows of one width with their sim times, preallocated and growable (side channels may burst)."""

    __slots__ = ("n", "times_us", "values")

    def __init__(self, width: int, capacity: int) -> None:
        self.times_us = np.empty(capacity, dtype=np.int64)
        self.values = np.empty((capacity, width))
        self.n = 0

    def append(self, time_us: int, row) -> None:
        if self.n == len(self.times_us):
            self.times_us = np.concatenate([self.times_us, np.empty_like(self.times_us)])
            self.values = np.concatenate([self.values, np.empty_like(self.values)])
        self.times_us[self.n] = time_us
        self.values[self.n] = row
        self.n += 1

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        out = self.times_us[: self.n].astype("timedelta64[us]"), self.values[: self.n].copy()
        self.n = 0
        return out


class ColumnWriter:
    """Sends batches of one stream on the ``sim_time`` timeline."""

    __slots__ = ("rr", "stream")

    def __init__(self, rr, stream) -> None:
        self.rr = rr
        self.stream = stream

    def take(self, block: RowBlock) -> tuple[list, np.ndarray]:
        """A block's rows and their time index, built once for all the entities that share it."""
        times, values = block.take()
        return [self.rr.TimeColumn(bp.TIMELINE, duration=times)], values

    def send(self, path: str, index: list, columns) -> None:
        self.stream.send_columns(path, indexes=index, columns=columns)

    def scalars(self, path: str, index: list, values: np.ndarray) -> None:
        # (N,) or (N, k): k series of one entity, one row per time.
        self.send(path, index, self.rr.Scalars.columns(scalars=values))
