"""CRC-16/MCRF4XX, the MAVLink frame checksum, in pure Python: the fallback of :mod:`atdm_sitl.mavlink.codec`
when the ``[fast]`` extra's ``fastcrc`` is not installed.

The same signature as ``fastcrc.crc16.mcrf4xx`` (``initial`` carries a running CRC on); the arithmetic
is pymavlink's own per-byte ``x25crc_slow`` (poly 0x1021 reflected, init 0xFFFF, no final XOR), so the
two paths agree bit for bit (tests/test_extras.py).
"""

from __future__ import annotations

from pymavlink.generator.mavcrc import x25crc_slow


def mcrf4xx(data: bytes | bytearray | memoryview, initial: int = 0xFFFF) -> int:
    """The CRC of ``data``, continuing from ``initial`` (0xFFFF starts a new one)."""
    crc = x25crc_slow()
    crc.crc = initial
    crc.accumulate(data)
    return crc.crc
