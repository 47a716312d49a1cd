"""Test doubles for the loop: a rigid-hub plant and a PD controller with fault hooks.

RigidHubPlant is an exact ZOH-integrated rigid hub, I θ̈ = τ − b θ̇, so tests
know the truth in closed form; z(L) is a synthetic decaying oscillation.
"""

from __future__ import annotations

import math
import time

import pytest

from rtctl.control.base import Controller
from rtctl.core.signals import Signal
from rtctl.core.plant import Applied, Measurement, Plant, PlantInfo, StrainCalibration


class RigidHubPlant(Plant):
    name = "rigid"

    def __init__(self, I=0.004, b=0.01, tach=True, tip=True, strain=False, torque_limit=2.0,
                 z0=0.01, nan_at=None, stale_from=None, fault_at=None, raise_at=None, theta0=0.0,
                 pacing=("lockstep", "realtime"), lose_at=()):
        super().__init__()
        self.I, self.b, self.tach, self.tip, self.strain = I, b, tach, tip, strain
        self.torque_limit, self.z0, self.theta0 = torque_limit, z0, theta0
        self.nan_at, self.stale_from, self.fault_at, self.raise_at = nan_at, stale_from, fault_at, raise_at
        self.pacings = pacing
        self.lose_at = set(lose_at)      # hardware pacing: reads after which 3 samples are lost
        self.m = Measurement()
        self.a = Applied()
        self.writes: list[float] = []
        self.safe_stops = 0
        self.closed = False
        self.reads = 0

    def _open(self, rate_hz, pacing):
        self.h = 1.0 / rate_hz
        self.pacing = pacing
        self.k = 0
        self.th, self.om, self.u = self.theta0, 0.0, 0.0
        self.first = True
        self.t0 = time.perf_counter()

    def _close(self):
        self.closed = True

    def _advance(self):
        # exact ZOH step of I w' = u - b w
        a = self.b / self.I
        e = math.exp(-a * self.h)
        w_inf = self.u / self.b
        om = w_inf + (self.om - w_inf) * e
        self.th += w_inf * self.h + (self.om - w_inf) * (1.0 - e) / a
        self.om = om
        self.k += 1

    def read(self):
        if self.raise_at is not None and self.reads == self.raise_at:
            from rtctl.core.errors import PlantError
            raise PlantError("test plant: device unplugged")
        if self.first:
            self.first = False
        elif self.pacing in ("lockstep", "hardware"):   # hardware: "block" for one sample
            self._advance()
            if self.reads in self.lose_at:
                for _ in range(3):
                    self._advance()
        else:
            target = int((time.perf_counter() - self.t0) / self.h)
            while self.k < target:
                self._advance()
        self.reads += 1
        m = self.m
        stale = self.stale_from is not None and self.reads > self.stale_from
        if not stale:
            m.t = self.k * self.h
            m.seq = self.k
        m.theta = self.th
        if self.nan_at is not None and self.reads > self.nan_at:
            m.theta = math.nan
        m.theta_dot = self.om if self.tach else math.nan
        t = self.k * self.h
        z = self.z0 * math.exp(-t) * math.cos(25.0 * t)
        m.z_tip = z if self.tip else math.nan
        m.strain_v = z * 3.0 / 0.419 ** 2 if self.strain else math.nan
        m.true_theta = self.th
        m.true_z_tip = z
        return m

    def write(self, torque_nm):
        assert math.isfinite(torque_nm), "a NaN reached plant.write"
        tau = max(-self.torque_limit, min(self.torque_limit, torque_nm))
        self.u = tau
        self.writes.append(tau)
        self.a.torque_nm = tau
        self.a.enabled = True
        return self.a

    def safe_stop(self):
        self.u = 0.0
        self.safe_stops += 1

    @property
    def stop_reason(self):
        if self.fault_at is not None and self.reads > self.fault_at:
            return "test plant: amplifier fault"
        return None

    def describe(self):
        sensors = ["theta", "true_theta", "true_z_tip"]
        if self.tach:
            sensors.append("theta_dot")
        if self.tip:
            sensors.append("z_tip")
        if self.strain:
            sensors.append("strain_v")
        return PlantInfo(name="rigid", kind="test", sensors=tuple(sensors),
                         torque_limit_nm=self.torque_limit, pacing=self.pacings, hub_inertia=self.I,
                         strain=StrainCalibration(1.0, 0.0, 0.419 ** 2 / 3.0))


class PDTest(Controller):
    name = "pd-test"
    signals = (Signal("steps", "1", "steps taken since reset", attr="n"),)

    def __init__(self, kp=0.5, kd=0.1, nan_at=None, sleep_s=0.0, hook=None, const=None):
        self.kp, self.kd, self.nan_at, self.sleep_s, self.hook, self.const = kp, kd, nan_at, sleep_s, hook, const
        self.n = 0

    def reset(self):
        self.n = 0

    def step(self, x, t, dt, fb):
        self.n += 1
        if self.hook is not None:
            self.hook(self.n)
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if self.nan_at is not None and self.n > self.nan_at:
            return math.nan
        if self.const is not None:
            return self.const
        return -self.kp * (x.theta - x.theta_d) - self.kd * x.theta_dot



@pytest.fixture
def rigid_plant():
    return RigidHubPlant


@pytest.fixture
def pd_controller():
    return PDTest


@pytest.fixture
def lockstep_cfg():
    """A short lockstep config with the identity actuator path."""
    from rtctl.run.config import load_run_config

    def make(**over):
        base = {"run.pace": "lockstep", "run.duration_s": 1.0, "run.rate_hz": 1000.0,
                "actuator.hysteresis": False, "actuator.faults": "none",
                "telemetry.enabled": False}
        base.update(over)
        return load_run_config("paper-sim", base)
    return make
