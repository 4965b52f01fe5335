"""The ULog writer against PX4's own reader (pyulog), and our reader against both."""

from __future__ import annotations

import io
import math
import struct

import numpy as np
import pyulog  # test extra ('.[test]'; our writer and reader never need it): missing it fails
import pytest

from daemon.flightlog import ulog
from daemon.flightlog.ulog import Format, ULogError, ULogWriter, read_ulog


FMT_A = Format.of("topic_a", "uint64_t timestamp;double[3] v;float f;int32_t i;uint8_t u;bool b;int16_t[2] s")
FMT_B = Format.of("topic_b", "uint64_t timestamp;uint32_t n;char[8] label")


def write_sample(path) -> None:
    with open(path, "wb") as fh:
        w = ULogWriter(fh, 123_456)
        w.info("sys_name", "offboardd")
        w.info("answer", 42)
        w.info("ratio", 0.25)
        w.parameter("MPC_XY_P", 0.95)
        w.parameter("COM_FLAGS", 7)
        w.add_topics([FMT_A, FMT_B])
        for k in range(10):
            w.write("topic_a", 1_000_000 + k * 20_000, 1.0 * k, -2.5, math.pi, 0.5, -k, 200, k % 2 == 0, -3, 4)
            if k % 5 == 0:
                w.write("topic_b", 1_000_000 + k * 20_000, k, b"abc")
        w.log("warning", 1_100_000, "failsafe reason=position_stale")
        w.log("info", 1_150_000, "tagged one", tag=7)
        w.sync()
        fh.write(ulog.dropout(120))
        fh.write(ulog.parameter("MPC_XY_P", 1.25))
        w.write("topic_a", 1_300_000, 9.0, 9.0, 9.0, 9.0, 9, 9, True, 9, 9)


def test_pyulog_reads_what_we_write(tmp_path):
    path = tmp_path / "a.ulg"
    write_sample(path)
    u = pyulog.ULog(str(path))
    assert not u.file_corruption
    assert u.start_timestamp == 123_456
    assert u.msg_info_dict["sys_name"] == "offboardd"
    assert u.msg_info_dict["answer"] == 42
    assert u.msg_info_dict["ratio"] == 0.25
    assert u.initial_parameters["MPC_XY_P"] == pytest.approx(0.95, abs=1e-7)
    assert u.initial_parameters["COM_FLAGS"] == 7
    assert [(n, v) for _, n, v in u.changed_parameters] == [("MPC_XY_P", 1.25)]
    a = u.get_dataset("topic_a").data
    assert len(a["timestamp"]) == 11
    np.testing.assert_array_equal(a["v[0]"][:10], np.arange(10.0))
    assert a["v[2]"][3] == math.pi  # doubles exactly
    assert a["f"][0] == pytest.approx(0.5)
    assert list(a["i"][:3]) == [0, -1, -2]
    assert a["u"][0] == 200 and a["s[1]"][0] == 4
    b = u.get_dataset("topic_b").data
    assert list(b["n"]) == [0, 5]
    msgs = [(m.log_level_str(), m.timestamp, m.message) for m in u.logged_messages]
    assert msgs == [("WARNING", 1_100_000, "failsafe reason=position_stale")]
    tagged = u.logged_messages_tagged[7]
    assert [(m.log_level_str(), m.message) for m in tagged] == [("INFO", "tagged one")]
    assert [d.duration for d in u.dropouts] == [120]


def test_our_reader_agrees_with_pyulog(tmp_path):
    path = tmp_path / "a.ulg"
    write_sample(path)
    u = pyulog.ULog(str(path))
    ours = read_ulog(path)
    assert ours.start_us == u.start_timestamp
    assert ours.info["sys_name"] == "offboardd" and ours.info["answer"] == 42
    assert ours.params == u.initial_parameters
    assert [(n, v) for _, n, v in ours.param_changes] == [(n, v) for _, n, v in u.changed_parameters]
    for ds in u.data_list:
        mine = ours.topics[ds.name]
        for key, column in ds.data.items():
            name, _, idx = key.partition("[")
            if mine.format.fields[[f.name for f in mine.format.fields].index(name)].type == "char":
                continue  # pyulog splits char arrays into single bytes; checked below
            got = mine[name] if not idx else mine[name][:, int(idx[:-1])]
            np.testing.assert_array_equal(np.asarray(got, dtype=column.dtype), column, err_msg=key)
    assert [(m.level, m.text) for m in ours.messages] == [(4, "failsafe reason=position_stale"), (6, "tagged one")]
    assert ours.messages[1].tag == 7
    assert ours.topics["topic_b"]["label"][0] == b"abc"  # numpy strips the NUL padding
    assert ours.dropouts == [(d.timestamp, d.duration) for d in u.dropouts] == [(1_180_000, 120)]


def test_format_rules():
    with pytest.raises(ValueError, match="first field must be 'uint64_t timestamp'"):
        Format.of("x", "double v;uint64_t timestamp")
    with pytest.raises(ValueError, match="unknown type"):
        Format.of("x", "uint64_t timestamp;quad v")
    assert Format.of("x", "uint64_t timestamp;double[3] v;bool b").size == 8 + 24 + 1
    assert FMT_A.text.startswith("topic_a:uint64_t timestamp;double[3] v;float f;")


def test_formats_only_before_data():
    w = ULogWriter(io.BytesIO(), 0)
    w.add_topics([FMT_A])
    with pytest.raises(RuntimeError):
        w.add_topics([FMT_B])


def test_bad_magic_names_file_and_offset(tmp_path):
    path = tmp_path / "x.ulg"
    path.write_bytes(b"not a ulog at all, just text\n" * 3)
    with pytest.raises(ULogError) as e:
        read_ulog(path)
    assert str(e.value) == f"{path}: offset 0: not a ULog file (bad magic)"


def test_truncated_file_is_an_error_naming_the_offset(tmp_path):
    path = tmp_path / "a.ulg"
    write_sample(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[:-5])  # the last data message loses 5 bytes
    with pytest.raises(ULogError) as e:
        read_ulog(cut)
    last_msg_offset = len(data) - (3 + 2 + FMT_A.size)
    assert e.value.truncated and e.value.offset == last_msg_offset
    assert f"{cut}: offset {last_msg_offset}: truncated" in str(e.value)
    partial = read_ulog(cut, allow_truncated=True)
    assert partial.truncated_at == last_msg_offset
    assert len(partial.topics["topic_a"]) == 10  # everything before the cut


def test_corrupt_message_is_an_error_naming_the_offset(tmp_path):
    path = tmp_path / "a.ulg"
    write_sample(path)
    data = bytearray(path.read_bytes())
    # find the first data message and damage its type byte
    first_d = data.index(struct.pack("<HBH", 2 + FMT_A.size, ord("D"), 0))
    data[first_d + 2] = 0xEE
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(data))
    with pytest.raises(ULogError) as e:
        read_ulog(bad)
    assert e.value.offset == first_d and "unknown message type 238" in str(e.value)
    # a data message whose size does not match its format
    data = bytearray(path.read_bytes())
    data[first_d : first_d + 2] = struct.pack("<H", 2 + FMT_A.size - 1)
    bad.write_bytes(bytes(data))
    with pytest.raises(ULogError, match=f"offset {first_d}: data for topic_a: {FMT_A.size - 1} bytes"):
        read_ulog(bad)


def test_header_only_file_is_truncated(tmp_path):
    path = tmp_path / "h.ulg"
    path.write_bytes(ulog.MAGIC + b"\x01")
    with pytest.raises(ULogError, match="too short for a ULog header"):
        read_ulog(path)
