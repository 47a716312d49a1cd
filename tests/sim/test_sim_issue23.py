"""What a new rig owner hit in replay and with a QUBE (#23)."""

from __future__ import annotations

import pytest

from rtctl.cli import main as cli
from sim_backend.identify_check import hidden_draw, record_sim


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return record_sim(hidden_draw(3), tmp_path_factory.mktemp("r23") / "rec", 1.0, "prbs", 3)


def test_replay_checks_out_before_the_work(rec, capsys, monkeypatch):
    import sim_backend.replay as rp

    def boom(*a, **k):
        raise AssertionError("replayed before --out was checked")
    monkeypatch.setattr(rp, "replay", boom)
    rc = cli(["replay", str(rec), "--config", "rotflex", "--out", "/proc/rp"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rtctl: error: --out '/proc/rp'") and len(err.strip().splitlines()) == 1


def test_a_non_simulator_config_does_not_point_back_to_the_qube(rec, capsys):
    rc = cli(["replay", str(rec), "--config", "qube-servo3"])
    err = capsys.readouterr().err
    assert rc == 2 and "QUBE-Servo has no such config" in err and "docs/quanser.md" in err
