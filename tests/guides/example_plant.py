"""The plant of docs/writing-a-plant.md, written by following it: a rigid hub
driven by the rig's DC motor, with a quantising encoder.

    J θ̈ = g V − b θ̇          J = I + ρ L³/3 (the hub and the link as a rigid rod),
                              g V − b_emf θ̇ the motor (rtctl.rig MotorDrive), b = b_emf + friction

integrated exactly over each period with the volts held (zero-order hold).
Lockstep (each read advances one period) and realtime pacing (each read
advances to the host clock's latest period boundary).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from rtctl.core.errors import PlantError
from rtctl.core.plant import Applied, Measurement, Plant, PlantInfo
from rtctl.rig import load_rig
from rtctl.core.schema import from_mapping, meta

PACINGS = ("lockstep", "realtime")
RATES_HZ = (1.0, 10_000.0)


@dataclass(frozen=True)
class RigidHubConfig:
    """`[plant]` keys of `rigid-hub` (one-line errors from rtctl.core.schema)."""

    rig: str = field(default="rotflex", metadata=meta(doc="the rig whose hub, link and motor are used"))
    initial_theta: float = field(default=0.0, metadata=meta(-10.0, 10.0, doc="hub angle at open [rad]"))


class RigidHubPlant(Plant):
    name = "rigid-hub"

    def __init__(self, config: RigidHubConfig | None = None):
        super().__init__()
        self.config = cfg = config or RigidHubConfig()
        rig = load_rig(cfg.rig)
        link = rig.link
        self.J = link.I + link.rho * link.L ** 3 / 3.0
        self.L = link.L
        self.drive = rig.drive
        if self.drive.is_torque_source:
            raise PlantError(f"rigid-hub needs a rig with a motor; rig {cfg.rig!r} has an ideal torque source")
        self.motor = rig.motor_params
        self.b_on = self.drive.hub_damping(rig.friction.hub_viscous_nm_s)   # back-EMF + friction
        self.b_off = rig.friction.hub_viscous_nm_s                         # open armature: friction only
        counts = rig.sensors.encoder_counts_per_rev
        self.q = 2.0 * math.pi / counts if counts else 0.0
        self._m = Measurement()        # reused: read() fills and returns it
        self._a = Applied()            # reused: write() fills and returns it
        self._enabled = False
        self.integ = None

    # -- lifecycle: output zero until open, enabled only after it --------------------------
    def _open(self, rate_hz: float, pacing: str) -> None:
        if pacing not in PACINGS:
            raise PlantError(f"rigid-hub pacing {pacing!r} is not supported; use one of {', '.join(PACINGS)}")
        self.period = 1.0 / rate_hz
        self._period_ns = round(1e9 * self.period)
        self._lockstep = pacing == "lockstep"
        self.theta, self.omega, self.k = self.config.initial_theta, 0.0, 0
        self._v = 0.0
        self._first = True
        self._enabled = True
        self._a.enabled = True

    def _close(self) -> None:
        self._enabled = False

    # -- hot path ---------------------------------------------------------------------------
    def read(self) -> Measurement:
        if self._first:
            self._first = False
            self._t0_ns = time.perf_counter_ns()
        elif self._lockstep:
            self._advance()
        else:
            target = (time.perf_counter_ns() - self._t0_ns) // self._period_ns
            while self.k < target:
                self._advance()
        m = self._m
        m.t = self.k * self.period
        m.seq = self.k
        q = self.q
        m.theta = math.floor(self.theta / q) * q if q else self.theta
        m.true_theta = self.theta
        m.current_a = self.drive.current_a(self._v, self.omega) if self._enabled else 0.0
        return m

    def _advance(self) -> None:
        """One period with the volts held: ω' = (g V − b ω)/J, exactly."""
        b = self.b_on if self._enabled else self.b_off
        a = self.drive.input_gain * self._v / self.J
        c = b / self.J
        T = self.period
        if c > 0.0:
            w_inf = a / c
            e = math.exp(-c * T)
            self.theta += w_inf * T + (self.omega - w_inf) * (1.0 - e) / c
            self.omega = w_inf + (self.omega - w_inf) * e
        else:
            self.theta += self.omega * T + 0.5 * a * T * T
            self.omega += a * T
        self.k += 1

    def write(self, torque_nm: float) -> Applied:
        a = self._a
        if not self._enabled:
            return a                              # after safe_stop the output stays zero
        if not math.isfinite(torque_nm):
            self.safe_stop()
            raise PlantError(f"rigid-hub write() got torque {torque_nm!r}; output set to zero")
        v = self.drive.volts_for_torque(torque_nm, self.omega)   # back-EMF compensated
        lim = self.motor.volt_limit
        sat = v > lim or v < -lim
        if sat:
            v = lim if v > 0.0 else -lim
        self._v = v
        a.volts = v
        a.torque_nm = self.drive.torque_for_volts(v, self.omega)
        a.saturated = sat
        a.enabled = True
        return a

    def safe_stop(self) -> None:
        self._v = 0.0
        self._enabled = False
        a = self._a
        a.torque_nm = 0.0
        a.volts = 0.0
        a.saturated = False
        a.enabled = False

    def describe(self) -> PlantInfo:
        return PlantInfo(
            name="rigid-hub", kind="simulator", sensors=("theta", "current_a", "true_theta"),
            torque_limit_nm=self.motor.stall_torque(), volt_limit_v=self.motor.volt_limit,
            rates_hz=RATES_HZ, pacing=PACINGS, link_length_m=self.L, hub_inertia=self.J,
            notes=f"rigid hub J = {self.J:.4g} kg m^2 on rig {self.config.rig}")


def create_plant(config: dict | None = None) -> RigidHubPlant:
    """The registry's factory: the `[plant]` table → the plant."""
    data = dict(config or {})
    data.pop("name", None)
    return RigidHubPlant(from_mapping(RigidHubConfig, data, where="plant"))
