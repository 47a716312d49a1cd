"""A second `rtctl emulate --link PATH` while one serves PATH refuses (issue 13):
before, it replaced the symlink and deleted it on exit, leaving the first
emulator unreachable."""

import os

import pytest

from rtctl.core.errors import PlantError

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="ptys are POSIX-only")


def test_second_link_on_a_live_path_refuses_and_leaves_the_first_alone(tmp_path):
    from drivers.serial.emulator import PtyLink
    link = str(tmp_path / "rig")
    first = PtyLink(link)
    try:
        with pytest.raises(PlantError, match=r"is live .*stop that one first or choose another --link"):
            PtyLink(link)
        assert os.readlink(link) == first.path and os.path.exists(link)
    finally:
        first.close()
    assert not os.path.lexists(link)


def test_dangling_link_of_a_dead_emulator_is_replaced(tmp_path):
    from drivers.serial.emulator import PtyLink
    link = str(tmp_path / "rig")
    os.symlink(str(tmp_path / "gone"), link)       # what an emulator killed with -9 leaves
    e = PtyLink(link)
    try:
        assert os.readlink(link) == e.path
    finally:
        e.close()


def test_close_never_deletes_a_link_another_emulator_made(tmp_path):
    from drivers.serial.emulator import PtyLink
    link = str(tmp_path / "rig")
    e = PtyLink(link)
    os.unlink(link)
    os.symlink("/dev/null", link)                  # someone else's now
    e.close()
    assert os.readlink(link) == "/dev/null"


def test_cli_refuses_in_one_line(tmp_path, emulator_factory):
    import subprocess
    import sys
    link = str(tmp_path / "rig")
    emulator_factory("--link", link)
    r = subprocess.run([sys.executable, "-m", "rtctl", "emulate", "--link", link],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("rtctl: error: --link") and "is live" in lines[0]
    assert os.path.exists(link)
