"""Words a new rig owner read (#23): each says what it means, once."""

import io
import types

import pytest

from rtctl.core.errors import ConfigError


def test_view_opens_a_replay_directory(tmp_path):
    from rtctl.cli.commands.view import rrd_path
    (tmp_path / "replay.rrd").write_bytes(b"")
    (tmp_path / "replay.json").write_text("{}")
    assert rrd_path(str(tmp_path)) == tmp_path / "replay.rrd"          # was: "telemetry off?"
    (tmp_path / "replay.rrd").unlink()
    with pytest.raises(ConfigError, match="replay directory"):
        rrd_path(str(tmp_path))


def test_status_line_shows_the_drops_once():
    from rtctl.cli.commands.run import StatusLine
    buf = io.StringIO()
    line = StatusLine(buf)
    tel = types.SimpleNamespace(status=lambda: "tel ok drops=3", dropped=3)
    row = types.SimpleNamespace(get=lambda k: 0.0)
    line(row, 0, tel)
    text = buf.getvalue()
    assert text.count("drop") == 1, text


def test_truncated_parquet_message_is_cut_at_a_word(tmp_path):
    from sim_backend.recording import RecordError, load_recording
    (tmp_path / "ticks.parquet").write_bytes(b"PAR1" + b"x" * 300)
    with pytest.raises(RecordError) as e:
        load_recording(tmp_path)
    msg = str(e.value)
    inner = msg[msg.index("(") + 1:msg.index("); the run")]
    assert inner.endswith((".", "...")) or len(inner) < 160, inner
    assert "parque)" not in msg


def test_printed_rerun_commands_work_without_an_activated_venv():
    from rtctl.telemetry.handle import attach_command
    from rtctl.telemetry.viewer import rerun_command
    cmd = attach_command("127.0.0.1", "9876")
    assert cmd.endswith("rerun+http://127.0.0.1:9876/proxy")
    first = rerun_command()[0]
    assert first != "rerun" and first in cmd                        # a full path, or python -m rerun
