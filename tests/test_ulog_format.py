"""The ULog encoder and writer against PX4's reference reader, pyulog: what is written is read back
exactly (header, flag bits, formats, info, parameters and defaults, data of every basic type, log
strings with their levels, sync markers), and the bytes are those the specification describes."""

from __future__ import annotations

import io
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from atdm_sitl.ulog import Field, LogLevel, MessageFormat, ULogWriter
from atdm_sitl.ulog import format as uf

EVERY_TYPE = MessageFormat(
    "every_type",
    [
        Field("uint64_t", "timestamp"),
        Field("int64_t", "i64"),
        Field("double", "f64"),
        Field("double", "f64s", 2),
        Field("float", "f32"),
        Field("float", "f32s", 3),
        Field("int32_t", "i32"),
        Field("uint32_t", "u32"),
        Field("int16_t", "i16"),
        Field("uint16_t", "u16"),
        Field("int8_t", "i8"),
        Field("uint8_t", "u8"),
        Field("bool", "flag"),
        Field("char", "tag", 4),
    ],
)
ATTITUDE = MessageFormat(
    "vehicle_attitude",
    [Field("uint64_t", "timestamp"), Field("uint64_t", "timestamp_sample"), Field("float", "q", 4)],
)


def _sample(i: int) -> tuple:
    """Known values for EVERY_TYPE sample i (floats exact in float32, extremes of the int types)."""
    return (
        1_000 + 4_000 * i,
        -(2**62) + i,
        math.pi * i,
        (1e300, -1e-300),
        0.5 + i,
        (-1.25, 2.0**-20, 3e38),
        -(2**31) + i,
        2**32 - 1 - i,
        -(2**15),
        2**16 - 1,
        -128,
        255 - i,
        i % 2 == 0,
        b"ab%02d" % i,
    )


def _flat(sample: tuple) -> list:
    out = []
    for v in sample:
        out.extend(v) if isinstance(v, tuple) else out.append(v)
    return out


def _read(data: bytes):
    return ULog(io.BytesIO(data))


def _write(formats=(EVERY_TYPE,), **kwargs) -> tuple[io.BytesIO, ULogWriter]:
    buf = io.BytesIO()
    return buf, ULogWriter(buf, formats, **kwargs)


def test_header_and_flag_bits_are_the_specified_bytes():
    assert uf.file_header(0x0102030405060708) == b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 0x0102030405060708)
    flags = uf.flag_bits(uf.COMPAT_DEFAULT_PARAMETERS)
    assert flags[:3] == struct.pack("<HB", 40, ord("B"))  # 8 + 8 compat/incompat bytes + 3 offsets
    assert flags[3:] == bytes([1] + [0] * 7 + [0] * 8) + bytes(24)
    buf, w = _write(start_time_us=123_456, default_parameters={})
    w.close()
    data = buf.getvalue()
    assert data[:16] == uf.file_header(123_456)
    assert data[16:19] == struct.pack("<HB", 40, ord("B"))  # the first message, at its fixed offset
    log = _read(data)
    assert log.start_timestamp == 123_456
    assert log.has_data_appended == 0 and not log.file_corruption
    assert log.has_default_parameters
    with pytest.raises(ValueError):
        uf.flag_bits(incompat_flags=0x02)  # a bit no reader knows: it would make the log unreadable


def test_format_definition_pads_like_px4_and_data_omits_the_padding():
    assert ATTITUDE.definition == (
        "vehicle_attitude:uint64_t timestamp;uint64_t timestamp_sample;float[4] q;"  # 32 bytes, no padding
    )
    status = MessageFormat("s", [Field("uint64_t", "timestamp"), Field("float", "x"), Field("bool", "ok")])
    assert status.definition == "s:uint64_t timestamp;float x;bool ok;uint8_t[3] _padding0;"
    assert status.payload_size == 13
    buf, w = _write((status,))
    enc = w.subscribe("s")
    msg = enc.encode(7, 1.5, True)
    assert msg == struct.pack("<HBH", 15, ord("D"), enc.msg_id) + struct.pack("<Qf?", 7, 1.5, True)
    w.write(msg)
    w.close()
    d = _read(buf.getvalue()).get_dataset("s")
    assert [f.field_name for f in d.field_data] == ["timestamp", "x", "ok"]  # padding not shown
    assert d.data["x"].tolist() == [1.5] and d.data["ok"].tolist() == [1]


def test_every_basic_type_reads_back_exactly():
    buf, w = _write()
    enc = w.subscribe("every_type")
    samples = [_sample(i) for i in range(50)]
    for s in samples:
        w.write(enc.encode(*_flat(s)))
    w.close()
    log = _read(buf.getvalue())
    assert not log.file_corruption
    d = log.get_dataset("every_type")
    assert [f.field_name for f in d.field_data] == EVERY_TYPE.field_names()
    names = EVERY_TYPE.field_names()
    for i, s in enumerate(samples):
        flat = _flat(s)
        tag = flat.pop()  # the char array: one bytes value, read back as chars
        for name, value in zip(names, flat):
            got = d.data[name][i]
            if isinstance(value, float) and name.startswith("f32"):
                assert got == np.float32(value), name
            else:
                assert got == value, name
        assert bytes(d.data[f"tag[{k}]"][i] for k in range(4)) == tag
    assert log.last_timestamp == samples[-1][0]


def test_info_multi_info_parameters_defaults_and_changes():
    buf, w = _write(
        (ATTITUDE,),
        info={"sys_name": "ATDM-SITL", "ver_sw_release": ("uint32_t", 0x010203FF), "time_ref_utc": -3600},
        info_multiple={"boot_note": ["first", "second"]},
        parameters={"MC_ROLL_P": 6.5, "COM_DISARM_LAND": 2.0, "EKF2_GPS_CTRL": 7},
        default_parameters={"MC_ROLL_P": 6.0},
    )
    enc = w.subscribe("vehicle_attitude")
    w.write(enc.encode(10_000, 10_000, 1.0, 0.0, 0.0, 0.0))
    w.parameter("MC_ROLL_P", 7.25)
    w.write(enc.encode(20_000, 20_000, 1.0, 0.0, 0.0, 0.0))
    w.close()
    log = _read(buf.getvalue())
    assert log.msg_info_dict == {"sys_name": "ATDM-SITL", "ver_sw_release": 0x010203FF, "time_ref_utc": -3600}
    assert log.get_version_info() == (1, 2, 3, 255)
    assert log.msg_info_multiple_dict == {"boot_note": [["first"], ["second"]]}
    assert log.initial_parameters == {"MC_ROLL_P": 6.5, "COM_DISARM_LAND": 2.0, "EKF2_GPS_CTRL": 7}
    assert isinstance(log.initial_parameters["EKF2_GPS_CTRL"], int)  # int32_t, not float
    assert log.get_default_parameters(0) == {"MC_ROLL_P": 6.0}
    assert log.changed_parameters == [(10_000, "MC_ROLL_P", 7.25)]  # dated by the sample before it


def test_log_strings_keep_level_time_and_tag():
    buf, w = _write((ATTITUDE,))
    w.log(LogLevel.WARNING, 5_000, "Arming denied: estimator not ready")
    w.log(LogLevel.from_mav_severity(6), 6_000, "Armed")
    w.log(LogLevel.ERROR, 7_000, "tagged", tag=3)
    w.close()
    log = _read(buf.getvalue())
    got = [(m.log_level_str(), m.timestamp, m.message) for m in log.logged_messages]
    assert got == [("WARNING", 5_000, "Arming denied: estimator not ready"), ("INFO", 6_000, "Armed")]
    tagged = log.logged_messages_tagged[3]
    assert [(m.log_level_str(), m.timestamp, m.message) for m in tagged] == [("ERROR", 7_000, "tagged")]
    assert LogLevel.from_mav_severity(0) is LogLevel.EMERGENCY and LogLevel.from_mav_severity(9) is LogLevel.DEBUG


def test_instances_of_one_format_are_separate_datasets():
    buf, w = _write((ATTITUDE,))
    first, second = w.subscribe("vehicle_attitude", 0), w.subscribe("vehicle_attitude", 1)
    assert (first.msg_id, second.msg_id) == (0, 1)
    w.write(first.encode(1_000, 1_000, 1.0, 0.0, 0.0, 0.0))
    w.write(second.encode(1_000, 1_000, 0.0, 1.0, 0.0, 0.0))
    w.close()
    log = _read(buf.getvalue())
    assert log.get_dataset("vehicle_attitude", 0).data["q[0]"].tolist() == [1.0]
    assert log.get_dataset("vehicle_attitude", 1).data["q[1]"].tolist() == [1.0]
    with pytest.raises(KeyError):
        w.subscribe("not_declared")


def test_batches_are_separated_by_sync_markers_and_a_cut_log_still_reads(tmp_path):
    path = tmp_path / "cut.ulg"
    with ULogWriter(path, (ATTITUDE,), buffer_bytes=256) as w:
        enc = w.subscribe("vehicle_attitude")
        for i in range(200):
            w.write(enc.encode(4_000 * (i + 1), 4_000 * (i + 1), 1.0, 0.0, 0.0, float(i)))
    data = path.read_bytes()
    assert data.count(uf.SYNC_MAGIC) >= 20
    assert w.bytes_written == len(data)
    log = _read(data)
    assert not log.file_corruption
    assert log._sync_seq_cnt == data.count(uf.SYNC_MAGIC)
    assert log.get_dataset("vehicle_attitude").data["q[3]"].tolist() == [float(i) for i in range(200)]
    cut = _read(data[: len(data) - 17])  # the process killed in the middle of a message
    n = len(cut.get_dataset("vehicle_attitude").data["timestamp"])
    assert 190 < n < 200


def test_invalid_formats_and_values_are_refused():
    with pytest.raises(ValueError, match="timestamp"):
        MessageFormat("m", [Field("float", "x")])
    with pytest.raises(ValueError, match="basic type"):
        Field("float32", "x")
    with pytest.raises(ValueError, match="duplicate"):
        MessageFormat("m", [Field("uint64_t", "timestamp"), Field("float", "x"), Field("int8_t", "x")])
    with pytest.raises(ValueError, match="padding"):
        MessageFormat("m", [Field("uint64_t", "timestamp"), Field("uint8_t", "_padding0", 3)])
    with pytest.raises(ValueError, match="exceeds"):
        uf.log_message(LogLevel.INFO, 0, "x" * 70_000)
    with pytest.raises(ValueError, match="int32_t or float"):
        uf.parameter("P", "1")
    with pytest.raises(ValueError, match="give the type"):
        uf.info("k", True)


def test_pyulog_command_line_tools_read_the_file(tmp_path):
    path = tmp_path / "t.ulg"
    with ULogWriter(path, (ATTITUDE,), info={"sys_name": "ATDM-SITL"}, parameters={"MC_ROLL_P": 6.5}) as w:
        enc = w.subscribe("vehicle_attitude")
        w.write(enc.encode(1_000, 1_000, 1.0, 0.0, 0.0, 0.0))
        w.log(LogLevel.WARNING, 1_000, "low battery")
    tools = Path(sys.executable).parent
    info = subprocess.run([str(tools / "ulog_info"), str(path)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "sys_name: ATDM-SITL" in info.stdout and "vehicle_attitude (0, 32)" in info.stdout
    msgs = subprocess.run([str(tools / "ulog_messages"), str(path)], capture_output=True, text=True, timeout=60)
    assert msgs.returncode == 0 and "WARNING: low battery" in msgs.stdout
    params = subprocess.run([str(tools / "ulog_params"), str(path)], capture_output=True, text=True, timeout=60)
    assert params.returncode == 0 and "MC_ROLL_P,6.5" in params.stdout.replace(" ", "")
