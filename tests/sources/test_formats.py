"""Motion file readers: CSV, MVNX, MCAP recordings, and format detection; errors name what is wrong."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from app.core.errors import FormatError
from app.operator.angles import ANGLE_NAMES
from app.sources.formats import detect_format, read_motion_file
from tests.sources.conftest import write_operator_mcap

FIRST_MVNX_FRAME = [-12.3, 1.4, -5.1, 20.2, 6.8, 22.4, 26.2, 79.8, 32.1, 1.4, -4.2, -76.9]  # data README


def _angles(n: int) -> np.ndarray:
    k = np.arange(n)[:, None]
    return 10.0 * np.sin(0.1 * k + np.arange(12)[None, :])  # (n, 12), well inside the human ranges


# --- CSV ---------------------------------------------------------------------------------------------------

def test_csv_any_column_order_extra_columns_ignored(tmp_path):
    a = _angles(5)
    order = list(reversed(ANGLE_NAMES))
    header = ["frame", *order[:6], "time_s", *order[6:], "note"]
    lines = [",".join(header)]
    for i in range(5):
        vals = dict(zip(ANGLE_NAMES, a[i], strict=True))
        lines.append(",".join([str(i), *[f"{vals[n]:.6f}" for n in order[:6]], f"{0.5 + i / 50:.4f}",
                               *[f"{vals[n]:.6f}" for n in order[6:]], "x"]))
    path = tmp_path / "take.csv"
    path.write_text("\n".join(lines) + "\n")
    track = read_motion_file(path)
    np.testing.assert_allclose(track.angles, a, atol=1e-6)
    np.testing.assert_allclose(track.t, 0.5 + np.arange(5) / 50, atol=1e-9)
    assert track.rate_hz == pytest.approx(50.0)


@pytest.mark.parametrize("time_name", ["t", "time", "time_s", "timestamp", "Time"])
def test_csv_time_column_names(tmp_path, time_name):
    path = tmp_path / "a.csv"
    path.write_text(",".join([time_name, *ANGLE_NAMES]) + "\n" + ",".join(["0.25"] + ["1"] * 12) + "\n")
    track = read_motion_file(path)
    assert track.t.tolist() == [0.25] and track.angles.shape == (1, 12)


def test_csv_missing_angle_column_is_named(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text(",".join(["t", *ANGLE_NAMES[:-1]]) + "\n" + ",".join(["0"] * 12) + "\n")
    with pytest.raises(FormatError, match="jRightWrist_z"):
        read_motion_file(path)


def test_csv_missing_time_column_lists_accepted_names(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text(",".join(["frame", *ANGLE_NAMES]) + "\n" + ",".join(["0"] * 13) + "\n")
    with pytest.raises(FormatError, match="time_s"):
        read_motion_file(path)


def test_csv_bad_number_names_line_and_column(tmp_path):
    path = tmp_path / "a.csv"
    rows = [",".join(["t", *ANGLE_NAMES])] + [",".join([str(i / 10)] + ["1"] * 12) for i in range(3)]
    fields = rows[3].split(",")
    fields[3] = "abc"  # line 4, third angle column
    rows[3] = ",".join(fields)
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(FormatError, match=r"line 4, column 'jRightT4Shoulder_z'.*'abc'"):
        read_motion_file(path)


def test_csv_time_going_backwards_names_the_line(tmp_path):
    path = tmp_path / "a.csv"
    rows = [",".join(["t", *ANGLE_NAMES])] + [",".join([t] + ["1"] * 12) for t in ("0", "0.1", "0.05")]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(FormatError, match="line 4: time goes backwards"):
        read_motion_file(path)


def test_csv_short_row_names_the_line(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text(",".join(["t", *ANGLE_NAMES]) + "\n" + ",".join(["0"] * 13) + "\n0,1,2\n")
    with pytest.raises(FormatError, match="line 3: 3 fields"):
        read_motion_file(path)


# --- MVNX --------------------------------------------------------------------------------------------------

def test_mvnx_real_export_first_frame_and_timing(shared_data):
    track = read_motion_file(shared_data / "test_mocap.mvnx")
    assert len(track) == 112  # 115 frames minus identity, tpose, tpose-isb
    np.testing.assert_allclose(track.angles[0], FIRST_MVNX_FRAME, atol=0.05)
    assert track.rate_hz == 60.0
    assert track.t[0] == 0.0 and track.t[1] == pytest.approx(0.017) and track.t[-1] == pytest.approx(1.85)
    assert "skipped 1 identity, 1 tpose, 1 tpose-isb" in track.source
    assert track.implausible_frames() == []


def test_mvnx_joints_found_by_name_not_position(shared_data, tmp_path):
    """Swap the order of two joints in <joints> and their values: the same angles must come back."""
    import re

    text = (shared_data / "test_mocap.mvnx").read_text()
    a = '<joint label="jRightShoulder">'
    b = '<joint label="jRightElbow">'
    blocks = {}
    for label in (a, b):
        start = text.index(label)
        blocks[label] = text[start:text.index("</joint>", start) + len("</joint>")]
    swapped = text.replace(blocks[a], "@@A@@").replace(blocks[b], blocks[a]).replace("@@A@@", blocks[b])

    def swap_values(m: re.Match) -> str:
        v = m.group(1).split()
        v[21:24], v[24:27] = v[24:27], v[21:24]  # jRightShoulder is joint 7, jRightElbow joint 8
        return f"<jointAngle>{' '.join(v)}</jointAngle>"

    swapped = re.sub(r"<jointAngle>([^<]*)</jointAngle>", swap_values, swapped)
    path = tmp_path / "swapped.mvnx"
    path.write_text(swapped)
    np.testing.assert_allclose(read_motion_file(path).angles[0], FIRST_MVNX_FRAME, atol=0.05)


def _mini_mvnx(frames: str, joints: str | None = None, version: str = "3") -> str:
    labels = ["jL5S1", "jRightT4Shoulder", "jRightShoulder", "jRightElbow", "jRightWrist"]
    joints = joints if joints is not None else "".join(f'<joint label="{j}"/>' for j in labels)
    return (f'<?xml version="1.0"?><mvnx version="{version}"><subject frameRate="100">'
            f"<joints>{joints}</joints><frames>{frames}</frames></subject></mvnx>")


def test_mvnx_older_version_without_time_attribute_uses_frame_rate(tmp_path):
    vals = " ".join(str(v) for v in range(1, 16))
    frames = '<frame type="tpose"><jointAngle>0</jointAngle></frame>' + "".join(
        f'<frame type="normal" index="{i}"><jointAngle>{vals}</jointAngle></frame>' for i in range(3))
    path = tmp_path / "old.mvnx"
    path.write_text(_mini_mvnx(frames))
    track = read_motion_file(path)
    np.testing.assert_allclose(track.t, [0.0, 0.01, 0.02])
    np.testing.assert_allclose(track.angles[0], np.arange(4, 16))  # joints 1..4 of <joints>
    assert "MVNX v3" in track.source and track.notes


def test_mvnx_missing_joint_lists_the_joints_there(tmp_path):
    path = tmp_path / "a.mvnx"
    path.write_text(_mini_mvnx('<frame type="normal" time="0"><jointAngle>1 2 3</jointAngle></frame>',
                               joints='<joint label="jL5S1"/>'))
    with pytest.raises(FormatError, match="lacks jRightT4Shoulder.*it has jL5S1"):
        read_motion_file(path)


def test_mvnx_short_joint_angle_names_the_frame(tmp_path):
    vals = " ".join(["1"] * 15)
    frames = (f'<frame type="normal" index="0" time="0"><jointAngle>{vals}</jointAngle></frame>'
              f'<frame type="normal" index="1" time="10"><jointAngle>1 2 3</jointAngle></frame>')
    path = tmp_path / "a.mvnx"
    path.write_text(_mini_mvnx(frames))
    with pytest.raises(FormatError, match="index='1'.*3 values, expected 15"):
        read_motion_file(path)


def test_mvnx_broken_xml_names_the_line(tmp_path):
    path = tmp_path / "a.mvnx"
    path.write_text('<?xml version="1.0"?>\n<mvnx version="4">\n<subject frameRate="60">\n<frames><frame>\n')
    with pytest.raises(FormatError, match="line"):
        read_motion_file(path)


# --- MCAP --------------------------------------------------------------------------------------------------

def test_mcap_recording_reads_sender_times(tmp_path):
    a = _angles(20)
    frames = [{"type": "frame", "seq": i, "t": 100.0 + i / 60, "angles": a[i].tolist(), "recv_t": 5.0 + i / 59}
              for i in range(20)]
    path = write_operator_mcap(tmp_path / "session.mcap", frames)
    track = read_motion_file(path)
    np.testing.assert_allclose(track.angles, a)
    np.testing.assert_allclose(track.t, 100.0 + np.arange(20) / 60)
    assert track.rate_hz == pytest.approx(60.0)
    assert "sender's t" in track.source


def test_mcap_without_sender_times_falls_back_to_recv_t(tmp_path):
    a = _angles(5)
    frames = [{"type": "frame", "seq": i, "t": None, "angles": a[i].tolist(), "recv_t": 2.0 + i / 30}
              for i in range(5)]
    track = read_motion_file(write_operator_mcap(tmp_path / "s.mcap", frames))
    np.testing.assert_allclose(track.t, 2.0 + np.arange(5) / 30)
    assert "recv_t" in track.source


def test_mcap_bad_message_names_index_and_field(tmp_path):
    frames = [{"type": "frame", "seq": 0, "t": 0.0, "angles": [0.0] * 12, "recv_t": 0.0},
              {"type": "frame", "seq": 1, "t": 0.1, "angles": [0.0] * 11, "recv_t": 0.1}]
    with pytest.raises(FormatError, match="message 1: field 'angles'"):
        read_motion_file(write_operator_mcap(tmp_path / "s.mcap", frames))


def test_mcap_without_operator_frames_lists_topics(tmp_path):
    with pytest.raises(FormatError, match="no /operator/frame messages.*/meta"):
        read_motion_file(write_operator_mcap(tmp_path / "s.mcap", []))


def test_crash_truncated_mcap_replays_up_to_its_last_complete_message(tmp_path):
    """A recording cut by a crash has no summary or footer and a half-written last record."""
    frames = [{"type": "frame", "seq": i, "t": i / 10, "angles": [float(i % 7)] * 12, "recv_t": i / 10}
              for i in range(50)]
    path = write_operator_mcap(tmp_path / "s.mcap", frames, chunk_size=512)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    track = read_motion_file(path)
    assert 5 < len(track) < 50
    np.testing.assert_allclose(track.angles[:, 0], [i % 7 for i in range(len(track))])
    assert "half-written record" in track.notes[0]


def test_mcap_cut_before_any_frame_is_a_format_error(tmp_path):
    frames = [{"type": "frame", "seq": 0, "t": 0.0, "angles": [0.0] * 12, "recv_t": 0.0}]
    path = write_operator_mcap(tmp_path / "s.mcap", frames)
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(FormatError, match="no /operator/frame messages"):
        read_motion_file(path)


# --- detection ---------------------------------------------------------------------------------------------

def test_format_is_picked_by_content_before_extension(tmp_path, shared_data):
    bvh_as_txt = tmp_path / "motion.txt"
    shutil.copy(shared_data / "cmu_example.bvh", bvh_as_txt)
    assert detect_format(bvh_as_txt) == "bvh"
    mvnx_as_xml = tmp_path / "take.xml"
    shutil.copy(shared_data / "test_mocap.mvnx", mvnx_as_xml)
    assert detect_format(mvnx_as_xml) == "mvnx"
    mcap = write_operator_mcap(tmp_path / "renamed.csv", [])
    assert detect_format(mcap) == "mcap"
    csv_no_ext = tmp_path / "take"
    csv_no_ext.write_text(",".join(["time", *ANGLE_NAMES]) + "\n")
    assert detect_format(csv_no_ext) == "csv"


def test_unknown_format_and_missing_file_are_clear(tmp_path):
    junk = tmp_path / "x.dat"
    junk.write_bytes(b"\x00\x01garbage")
    with pytest.raises(FormatError, match="unknown motion file format.*BVH"):
        read_motion_file(junk)
    with pytest.raises(FormatError, match="no such file"):
        read_motion_file(tmp_path / "nope.bvh")


def test_recording_written_by_the_service_recorder_replays(tmp_path):
    """The console's own recorder (app/recording/recorder.py) writes what replay reads."""
    from app.recording.recorder import Recorder
    from app.recording.topics import OPERATOR_FRAME, ROBOT_TARGET

    a = _angles(30)
    rec = Recorder(tmp_path / "take.mcap", "take", "teleop", {"robot": "gen3"})
    for i in range(30):
        rec.tap(OPERATOR_FRAME, {"type": "frame", "seq": i, "t": None, "angles": a[i].tolist(),
                                 "recv_t": 50.0 + i / 40})
        rec.tap(ROBOT_TARGET, {"type": "target", "seq": i, "q": [0.0] * 7, "recv_t": 50.0 + i / 40})
    rec.stop()
    track = read_motion_file(tmp_path / "take.mcap")
    np.testing.assert_allclose(track.angles, a)
    np.testing.assert_allclose(track.t, 50.0 + np.arange(30) / 40)
    assert track.rate_hz == pytest.approx(40.0)
