"""A real Dask cluster on 127.0.0.1: a `dask scheduler` and two `dask worker`
processes, each its own process. A 4-scenario compare through --cluster gives
the local run's table.json; a 6-trial tune finishes although one worker is
killed mid-study, with the same trials as the same tune run locally."""

import json
import socket
import subprocess
import sys
import time

import pytest

from rtctl.cli.main import main

pytest.importorskip("distributed")
pytest.importorskip("optuna")
pq = pytest.importorskip("pyarrow.parquet")

SCEN = '''
[defaults]
duration_s = 1.5
faults = "paper"
[[matrix]]
name = "c-{tip_mm}-{rate_hz}"
initial_tip_m = [0.0, 0.02]
rate_hz = [1000.0, 500.0]
'''

TUNE_SCEN = '''
[defaults]
duration_s = 2.0
faults = "paper"
[[scenario]]
name = "t-tip20"
initial_tip_m = 0.02
[[scenario]]
name = "t-tip0-500"
rate_hz = 500.0
'''


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen(dask + ["scheduler", "--host", "127.0.0.1", "--port", str(port),
                                      "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 30
        while True:                                 # the scheduler accepts connections
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError("dask scheduler did not start")
                time.sleep(0.2)
        workers = [subprocess.Popen(dask + ["worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                            "--name", f"w{i}"], stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL) for i in range(2)]
        procs += workers
        with Client(addr, timeout="20s") as c:
            c.wait_for_workers(2, timeout=60)
        yield addr, workers
    finally:
        for p in reversed(procs):
            p.kill()
            p.wait(timeout=30)


def _results(path):
    data = json.loads(path.read_text())
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in data["results"]]


def test_compare_through_the_cluster_equals_the_local_run(cluster, tmp_path, capsys):
    addr, _ = cluster
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    common = ["compare", "--scenario", str(f), "--controller", "hiftc-tuned", "--figures", "off"]
    rc_via = main([*common, "--cluster", addr, "--out", str(tmp_path / "dask")])
    assert f"Dask {addr}" in capsys.readouterr().out
    rc_local = main([*common, "--jobs", "1", "--out", str(tmp_path / "local")])
    assert rc_via == rc_local and rc_via in (0, 1)
    a, b = _results(tmp_path / "dask" / "table.json"), _results(tmp_path / "local" / "table.json")
    assert len(a) == 4 and a == b


def test_tune_survives_a_killed_worker_and_matches_the_local_tune(cluster, tmp_path, monkeypatch, capsys):
    import rtctl.study.tune
    addr, workers = cluster
    f = tmp_path / "t.toml"
    f.write_text(TUNE_SCEN)
    common = ["tune", "--scenario", str(f), "--trials", "6", "--batch", "2", "--seed", "3"]
    line = rtctl.study.tune._progress_line

    def kill_after_the_first_trial(done, *a):
        if done == 1:                   # the batch's other trial is still running
            workers[0].kill()
            workers[0].wait(timeout=30)
        return line(done, *a)

    monkeypatch.setattr(rtctl.study.tune, "_progress_line", kill_after_the_first_trial)
    rc = main([*common, "--cluster", addr, "--out", str(tmp_path / "dask")])
    out = capsys.readouterr().out
    assert workers[0].poll() is not None and "trials 6/6" in out      # the study went on without it
    monkeypatch.setattr(rtctl.study.tune, "_progress_line", line)
    assert main([*common, "--jobs", "1", "--out", str(tmp_path / "local")]) == rc
    ta, tb = (pq.read_table(tmp_path / d / "trials.parquet").to_pydict() for d in ("dask", "local"))
    assert ta["state"] == ["COMPLETE"] * 6
    for col in ta:                                 # batches are told in trial order: the same study
        if col.startswith(("param.", "margin")):
            assert ta[col] == tb[col], col
    rep = json.loads((tmp_path / "dask" / "report.json").read_text())
    assert rep["trials_complete"] == 6 and rep["best"]["margin"] == max(ta["margin"])
