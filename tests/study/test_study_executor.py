"""The study executor: options, the local pool's lost-worker retry, the hints
when an optional extra is missing."""

import sys
import time

import pytest

from rtctl.core.errors import ConfigError
from rtctl.study.executor import ExecutorSpec, TaskPool, parse_spec


def test_spec_parsing():
    assert parse_spec(3, None) == ExecutorSpec(jobs=3)
    assert parse_spec(None, "local:2") == ExecutorSpec(jobs=2, cluster="local:2")
    assert parse_spec(None, "tcp://10.0.0.5:8786").cluster == "tcp://10.0.0.5:8786"
    for bad, needle in (((0, None), "--jobs = 0"), ((None, "local:0"), "local:N"),
                        ((None, "dask://x"), "tcp://HOST:PORT"), ((None, "tcp://host"), "tcp://HOST:PORT"),
                        ((2, "local:2"), "not both")):
        with pytest.raises(ConfigError, match=needle):
            parse_spec(*bad)


def test_in_process_and_pool_give_the_same_results_in_any_order():
    items = [10 ** 5 + i for i in range(8)]
    with TaskPool(ExecutorSpec(jobs=1)) as p1, TaskPool(ExecutorSpec(jobs=2)) as p2:
        a = dict(p1.map_unordered(sum, [range(n) for n in items]))
        b = dict(p2.map_unordered(sum, [range(n) for n in items]))
    assert a == b == {i: n * (n - 1) // 2 for i, n in enumerate(items)}


def test_a_killed_local_worker_costs_a_retry_not_the_study():
    n = 10 ** 7                                 # ~0.1-0.3 s of work per task
    with TaskPool(ExecutorSpec(jobs=2)) as pool:
        ids = [pool.submit(sum, range(n + i)) for i in range(4)]
        deadline = time.monotonic() + 20
        while not pool._backend._processes and time.monotonic() < deadline:   # the pool's workers are up
            time.sleep(0.01)
        time.sleep(0.05)
        victim = next(iter(pool._backend._processes.values()))
        victim.kill()                           # as the OOM killer would
        got = {}
        while pool.pending:
            tid, v = pool.next_done()
            got[tid] = v
        assert pool.retries >= 1
    assert got == {t: (n + i) * (n + i - 1) // 2 for i, t in enumerate(ids)}


def test_missing_dask_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)          # import fails as if not installed
    with pytest.raises(ConfigError, match=r"pip install 'rtctl\[cluster\]'"):
        TaskPool(parse_spec(None, "local:1"))


def test_missing_optuna_says_how_to_get_it(monkeypatch, tmp_path, capsys):
    from rtctl.cli.main import main
    monkeypatch.setitem(sys.modules, "optuna", None)
    assert main(["tune", "--out", str(tmp_path)]) == 2
    assert "pip install 'rtctl[tune]'" in capsys.readouterr().err
