"""bench-loop's cyclictest parsing on a hand-made histogram (no cyclictest needed)."""

from __future__ import annotations

import pytest

from rtctl.bench.loop import parse_cyclictest


def test_parse_cyclictest_histogram():
    lines = ["# /dev/cpu_dma_latency set to 0us"]
    counts = {10: 500, 11: 300, 12: 150, 40: 40, 900: 9}     # 999 samples in range
    for b in range(0, 1000):
        lines.append(f"{b:06d} {counts.get(b, 0):06d}")
    lines += ["# Total: 000001000", "# Min Latencies: 00010", "# Avg Latencies: 00020",
              "# Max Latencies: 150000", "# Histogram Overflows: 00001"]
    s = parse_cyclictest("\n".join(lines))
    assert s["n"] == 1000 and s["cycles"] == 1000 and s["overflows"] == 1
    assert s["p50"] == 10.0            # 500th sample
    assert s["p99"] == 40.0            # 990th sample: 500+300+150+40 = 990
    assert s["p999"] == 900.0          # 999th
    assert s["max"] == 150000.0


def test_parse_cyclictest_rejects_garbage():
    with pytest.raises(ValueError):
        parse_cyclictest("cyclictest: unknown option\n")


@pytest.mark.parametrize("config, says", [("serial-rotflex", "plant 'serial' is a device"),
                                          ("no-such-preset", "unknown preset 'no-such-preset'")])
def test_the_estimator_bench_refuses_a_device_or_bad_config_in_one_line(capsys, config, says):
    from rtctl.bench.estimator import main
    assert main(["--config", config, "--steps", "10"]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err
