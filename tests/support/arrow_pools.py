"""Arrow starts its CPU and I/O thread pools (unnamed native threads) on first use and keeps them for
the life of the process. A test module that reads or writes Parquet calls :func:`start` at import, so
the pools exist before any test's leak snapshot and no test is blamed for them."""

from __future__ import annotations

import io


def start() -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(pa.table({"x": [1]}), buf)
    pq.read_table(io.BytesIO(buf.getvalue()))
