"""An in-process device behind a pyserial-like port, in simulated time.

`DevicePort` is enough of `serial.Serial` for `SerialPlant`, wired straight to
an emulator `Device`: deterministic and fast, for tests and for trying the
plant without a pty (`SerialPlant(cfg, port_factory=lambda *a, **k: port)`).
"""

from __future__ import annotations

import serial

from rtctl.rig.motor import MOTORS

from . import emulator as E
from . import plant as SP


def make_device(rate_hz: float = 1000.0, watchdog_ms: int = 100, tip0_m: float = 0.0,
                strain_noise_v: float = 0.0, motor: str = "srv02", protocol_minor: int = E.P.PROTOCOL_MINOR,
                strain_gain: float = E.GAUGE_V_PER_CURVATURE, reported_gain: float | None = None) -> E.Device:
    """The emulator's device (SRV02 + ROTFLEX physics by default), noise-free by default;
    protocol_minor 0 = a 1.0 device; reported_gain = what its GAUGE_INFO says (None = the truth)."""
    tick_us = round(1e6 / rate_hz)
    rig = E.EmulatedRig(tick_us * 1e-6, motor=MOTORS[motor], rig=E.RIG_OF_MOTOR[motor], tip0_m=tip0_m,
                        strain_noise_v=strain_noise_v, strain_gain_v_per_curvature=strain_gain)
    return E.Device(rig, base_tick_us=tick_us, watchdog_ms=watchdog_ms, protocol_minor=protocol_minor,
                    reported_gain=reported_gain)


class DevicePort:
    """Enough of serial.Serial for SerialPlant, wired to an in-process Device.

    Time is simulated: a read that finds no bytes advances the device until
    it sends something (at most `max_wait_ticks`, then it times out), and in host-paced use each POLL stands for one host period of
    `poll_ticks` device ticks. `mangle(frame) -> bytes` may corrupt what the
    device sends; `inject` bytes are delivered before the device's next output."""

    _POLL = E.P.encode("POLL")

    def __init__(self, device: E.Device, mangle=None, poll_ticks: int = 2):
        self.dev = device
        self.rx = bytearray()
        self.now_us = 0
        self.mangle = mangle
        self.written = bytearray()
        self.closed = False
        self.dead = False
        self.timeout = 0.01
        self.inject = bytearray()
        self.poll_ticks = poll_ticks
        self.max_wait_ticks = 8                    # then the read "times out" (returns b"")

    def _pull(self):
        if self.inject:
            self.rx += self.inject
            self.inject.clear()
        for f in self.dev.tx:
            self.rx += self.mangle(f) if self.mangle else f
        self.dev.tx.clear()

    def _check(self):
        if self.dead:
            raise serial.SerialException("device reports readiness to read but returned no data")

    def write(self, data):
        self._check()
        self.written += data
        if bytes(data) == self._POLL:
            for _ in range(self.poll_ticks):
                self.now_us += self.dev.base_tick_us
                self.dev.tick(self.now_us)
        self.dev.receive(bytes(data), self.now_us)
        self._pull()
        return len(data)

    @property
    def in_waiting(self):
        self._check()
        return len(self.rx)

    def read(self, n=1):
        self._check()
        for _ in range(self.max_wait_ticks):          # a blocking read: wait for the next bytes
            if self.rx:
                break
            self.now_us += self.dev.base_tick_us
            self.dev.tick(self.now_us)
            self._pull()
        out = bytes(self.rx[:n])
        del self.rx[:n]
        return out

    def reset_input_buffer(self):
        self.rx.clear()

    def flush(self):
        self._check()

    def close(self):
        self.closed = True


def open_plant(device=None, *, rate=500.0, pacing="hardware", mangle=None, **cfg):
    device = device or make_device()
    port = DevicePort(device, mangle)
    plant = SP.SerialPlant(SP.load_config({"port": "fake://dev", **cfg}),
                           port_factory=lambda *a, **k: port)
    plant.open(rate, pacing)
    return plant, port
