"""The emulated rig and its simulator twin agree (issue 22's open finding).

`rtctl emulate` is built from the same rig model as `--plant sim`: the serial
preset run on the emulator in device time (drivers/serial/loopback.py) and on
the simulator with the same rig, the emulator's gauge and the one-period delay
the preset declares (plant.sensor_delay) must give the same run up to what the
two still do differently (docs/serial.md "The emulated rig and its simulator
twin"): the serial plant compensates back-EMF with its filtered, delayed
encoder speed where the simulator takes the true one (the commands differ by
< 0.4 V), the 1 mV DAC and the 16-bit gauge ADC, and with gauge noise on, two
different noise sequences. Before the fix (the emulator let an initial tip go
at START, two periods before the host's first command took effect) the hub
angles parted by 20 counts and the innovation peaked at 4.28 against 0.24.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import rtctl.core.registry as registry
from drivers.serial.emulator import GAUGE_V_PER_CURVATURE
from rtctl.run.config import SafetySection, load_run_config
from rtctl.run.runner import run

RATE, SECONDS, TIP = 500.0, 1.0, 0.088
COUNT = 2.0 * math.pi / 4096                     # the encoder's count [rad]
RUN = {"run.rate_hz": RATE, "run.duration_s": SECONDS, "telemetry.enabled": False,
       "safety.innovation_model_error": 0.1}     # the allowance the finding was measured at


def _emulated(monkeypatch, noise_v):
    from drivers.serial import plant as SP
    from drivers.serial.loopback import DevicePort, make_device

    def factory(config):
        device = make_device(rate_hz=1000.0, strain_noise_v=noise_v, tip0_m=TIP)   # `rtctl emulate`'s rig
        return SP.SerialPlant(SP.load_config({**config, "port": "loopback://"}),
                              port_factory=lambda *a, **k: DevicePort(device))
    monkeypatch.setitem(registry.PLANTS.entries, "serial", registry.Entry("serial", factory))
    cfg = load_run_config("serial-rotflex", {**RUN, "plant.name": "serial", "plant.port": "loopback://",
                                             "run.pace": "hardware"})
    return run(cfg, record_dir=None, telemetry=None)


def _twin(noise_v):
    cfg = load_run_config("serial-rotflex", {
        **RUN, "plant.name": "sim", "plant.rig": "rotflex", "plant.initial_tip_m": TIP,
        "plant.sensor_delay": True,                                  # the device's one-period delay
        "plant.strain_gain_v_per_curvature": GAUGE_V_PER_CURVATURE,  # the emulator's gauge (the rig's: 10 V)
        "plant.strain_noise_v": noise_v})
    return run(cfg, record_dir=None, telemetry=None)


@pytest.mark.parametrize("noise_v", [0.0, 0.002])
def test_the_emulated_rig_in_device_time_runs_as_its_simulator_twin(monkeypatch, noise_v):
    emu, sim = _emulated(monkeypatch, noise_v), _twin(noise_v)
    assert emu.ok and sim.ok
    n = int(SECONDS * RATE) + 1
    assert len(emu.col("t")) == len(sim.col("t")) == n
    assert np.abs(emu.col("t") - sim.col("t")).max() < 1e-9          # the same sample instants
    if noise_v == 0.0:       # the same release: samples 0 and 1 read the held link, 2 the moving one
        for r in (emu, sim):
            assert r.col("strain_v")[0] == r.col("strain_v")[1] != r.col("strain_v")[2]
    # hub angle: the same floor-quantised encoder; a sub-count difference of the hub
    # (the back-EMF compensation's) shows as one count -- measured 1 count with the
    # noise off and on; 3 allows two more (before the fix: 20)
    assert np.abs(emu.col("theta_meas") - sim.col("theta_meas")).max() <= 3 * COUNT + 1e-12
    # gauge: released from 2.95 V (88 mm at 2 V per 1/m); the rms difference over 1 s
    # is 27 mV with the noise off (the compensation's: 1/3 of that with the true speed
    # in the serial plant's compensation), 29 mV with 2 mV noise (two sequences add
    # 2.8 mV rms); bound 3 % of the release reading (before the fix: 424 mV)
    d = emu.col("strain_v") - sim.col("strain_v")
    assert math.sqrt(float(np.mean(d * d))) <= 0.03 * abs(sim.col("strain_v")[0])
    # innovation: the moving mean's peak of the same size. Noise off, deterministic:
    # 0.257 vs 0.242 (before the fix 4.28 vs 0.24). With 2 mV noise the peak depends on
    # the noise sequence: 0.28-0.78 on the twin over plant.seed 0-7; the emulated rig's
    # 0.32 (before the fix 4.28)
    pe = emu.summary["safety"]["innovation_mean_peak"]
    ps = sim.summary["safety"]["innovation_mean_peak"]
    if noise_v == 0.0:
        assert pe == pytest.approx(ps, rel=0.2)
    else:
        assert max(pe, ps) < 1.0 < SafetySection().innovation_bound
