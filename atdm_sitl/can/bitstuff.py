"""Exact bit length of a classic CAN frame on the wire, bit stuffing included (ISO 11898-1).

A CAN 2.0A data frame is SOF(1) ID(11) RTR(1) IDE(1) r0(1) DLC(4) DATA(8n) CRC(15) — the 34 + 8n
bits that are stuffed — then CRC delimiter(1) ACK slot(1) ACK delimiter(1) EOF(7), and the
intermission IFS(3) before the next frame may start: 47 + 8n bits without stuffing. After five
equal bits the transmitter inserts one of the opposite level; the inserted bit counts toward the next
run. The worst case adds floor((34 + 8n - 1) / 4) bits: an 8-byte frame takes 111..135 bits.

The CRC is the CAN CRC-15 (polynomial 0x4599) over SOF..DATA, so the count is exact for the actual
ID and payload, not a bound.
"""

from __future__ import annotations

from functools import lru_cache

#: Bits after the stuffed region: CRC delimiter, ACK slot, ACK delimiter, EOF, intermission.
TRAILER_BITS = 1 + 1 + 1 + 7 + 3
#: Error frame: error flag (6) + up to 6 superposed flags from other nodes + delimiter (8).
#: We charge the common case where every receiver flags at once: 6 + 8, then the intermission.
ERROR_FRAME_BITS = 6 + 8 + 3
#: Extra bits an error-passive transmitter waits ("suspend transmission") after its frame.
SUSPEND_TRANSMISSION_BITS = 8


def crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def frame_bits_unstuffed(
    arbitration_id: int, data: bytes, *, remote: bool = False, dlc: int | None = None
) -> list[int]:
    """SOF..CRC of a standard (11-bit) frame, MSB first, dominant = 0."""
    n = len(data) if dlc is None else dlc
    bits = [0] + _bits(arbitration_id, 11) + [1 if remote else 0, 0, 0] + _bits(n, 4)
    if not remote:
        for byte in data:
            bits += _bits(byte, 8)
    return bits + _bits(crc15(bits), 15)


def stuff_count(bits: list[int]) -> int:
    """Number of stuff bits the transmitter inserts into ``bits``."""
    count = 0
    run_level, run_len = -1, 0
    for b in bits:
        if b == run_level:
            run_len += 1
        else:
            run_level, run_len = b, 1
        if run_len == 5:
            count += 1
            run_level, run_len = 1 - b, 1  # the stuff bit starts the next run
    return count


@lru_cache(maxsize=4096)
def frame_bit_count(arbitration_id: int, data: bytes, remote: bool = False, dlc: int | None = None) -> int:
    """Bits the frame occupies the bus for, including stuffing and the 3-bit intermission."""
    body = frame_bits_unstuffed(arbitration_id, data, remote=remote, dlc=dlc)
    return len(body) + stuff_count(body) + TRAILER_BITS


def worst_case_bit_count(n_bytes: int) -> int:
    """47 + 8n + floor((34 + 8n - 1) / 4): the bound every bus-load budget uses."""
    return 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4


def bits_before_ack_delimiter(arbitration_id: int, data: bytes, remote: bool = False) -> int:
    """Where a CRC error is flagged: after the ACK delimiter (stuffed body + CRC delim + ACK + delim)."""
    body = frame_bits_unstuffed(arbitration_id, data, remote=remote)
    return len(body) + stuff_count(body) + 3
