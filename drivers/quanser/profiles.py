"""Rig profiles: everything site- or rig-specific about a Quanser setup.

A profile is a TOML file (`drivers/quanser/profiles/<name>.toml`, or any path)
validated into the frozen dataclasses below with `rtctl.core.schema`, so a typo or
an out-of-range value is one `ConfigError` line naming the dotted key.  The
driver hard-codes no channel, gain or constant: it reads them all from here.
A calibration file (written by `rtctl calibrate`) then overrides the
encoder zero, the potentiometer offset and the strain-gauge offset and gain.

Channel numbers follow the HIL API: analog/encoder/digital channels are
zero-based, "other" channels use Quanser's numbering (QUBE tachometer 14000,
LEDs 11000-11002).  -1 means "not wired".
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from rtctl.core.errors import ConfigError
from rtctl.rig import load_rig
from rtctl.rig.motor import MOTORS, MotorParams, motor_with
from rtctl.core.schema import from_mapping, meta
from rtctl.core.tomlfile import read_toml_file

from ..calibration import Calibration

# A profile's link defaults: the ROTFLEX link (rtctl/rig/rigs/rotflex.toml).
ROTFLEX = load_rig("rotflex").link

PROFILE_DIR = Path(__file__).with_name("profiles")

CARD_TYPES = ("qube_servo2_usb", "qube_servo3_usb", "q2_usb", "q8_usb")
CLOCKS = ("HARDWARE_CLOCK_0", "HARDWARE_CLOCK_1", "SYSTEM_CLOCK_1")
QLABS_PORTS = (18920, 18921, 18922, 18923)
NONE = -1  # "channel not wired"


@dataclass(frozen=True)
class CardConfig:
    type: str = field(default="qube_servo3_usb", metadata=meta(choices=CARD_TYPES))
    # Card identifier: "0" for the first card; for Quanser Interactive Labs a
    # tcpip URI with "{port}" substituted from `tcp_port` (e.g. the virtual QUBE).
    identifier: str = "0"
    tcp_port: int = field(default=0, metadata=meta(0, 65535, doc="0 = identifier has no {port}"))
    # "sdk": Quanser's quanser.hardware; "fake": drivers.quanser.fake_hil (test double)
    provider: Literal["sdk", "fake"] = "sdk"
    # Operating systems whose Quanser SDK supports this card (HIL SDK docs; docs/sources.md).
    platforms: tuple[str, ...] = ("linux", "windows")

    def resolved_identifier(self) -> str:
        if "{port}" in self.identifier:
            return self.identifier.replace("{port}", str(self.tcp_port))
        return self.identifier

    def validate(self) -> None:
        for p in self.platforms:
            if p not in ("linux", "windows"):
                raise ConfigError(f"card.platforms entry {p!r} is not allowed; use 'linux' or 'windows'")
        if "{port}" in self.identifier and self.tcp_port not in QLABS_PORTS:
            raise ConfigError(f"card.tcp_port = {self.tcp_port} is out of range; Quanser Interactive "
                              f"Labs listens on {QLABS_PORTS[0]}-{QLABS_PORTS[-1]} (use --port)")


@dataclass(frozen=True)
class HubConfig:
    """Hub angle: encoder (relative, quadrature) and/or potentiometer (absolute)."""

    source: Literal["encoder", "pot"] = "encoder"     # which sensor is theta
    encoder_channel: int = field(default=0, metadata=meta(-1, 63))
    counts_per_rev: int = field(default=2048, metadata=meta(1, 1 << 24))  # quadrature counts
    encoder_sign: int = field(default=1, metadata=meta(choices=(1, -1)))
    zero_encoder_at_open: bool = True   # rest position at open is theta = 0
    pot_channel: int = field(default=NONE, metadata=meta(-1, 63))       # analog input
    # SRV02 potentiometer: 35.2 deg/V = 0.6144 rad/V; the sign is the wiring's
    # (-0.614 in the usual wiring, docs/sources.md); `rtctl calibrate` checks it against the encoder.
    pot_rad_per_volt: float = -0.6144
    pot_offset_v: float = 0.0            # pot volts at theta = 0 (calibration)
    # Both sensors present: |encoder - pot| beyond this stops the run.
    cross_check_rad: float = field(default=0.15, metadata=meta(0.0, math.pi, lo_open=True))

    def validate(self) -> None:
        if self.source == "encoder" and self.encoder_channel < 0:
            raise ConfigError("hub.source = 'encoder' needs hub.encoder_channel >= 0")
        if self.source == "pot" and self.pot_channel < 0:
            raise ConfigError("hub.source = 'pot' needs hub.pot_channel >= 0")
        if self.pot_channel >= 0 and self.pot_rad_per_volt == 0.0:
            raise ConfigError("hub.pot_rad_per_volt must be non-zero when hub.pot_channel is wired")


@dataclass(frozen=True)
class SpeedConfig:
    """Hub speed for back-EMF compensation (the estimator computes its own)."""

    source: Literal["tach", "differentiator"] = "differentiator"
    tach_channel: int = field(default=NONE, metadata=meta(-1, 1 << 20))   # other input, counts/s
    # Filtered differentiator A s/(s + A), Tustin (Quanser practice, A ~ 50 rad/s at 500 Hz).
    filter_rad_s: float = field(default=50.0, metadata=meta(0.0, 1e4, lo_open=True))

    def validate(self) -> None:
        if self.source == "tach" and self.tach_channel < 0:
            raise ConfigError("speed.source = 'tach' needs speed.tach_channel (QUBE: 14000)")


@dataclass(frozen=True)
class StrainConfig:
    """Strain gauge at the link root, on an analog input.

    z(L) = (v - offset_v) * tip_m_per_volt  (static gain, from the gain check)
    z''(0) = z(L) / tip_per_curvature       (static tip-load shape: L^2 / 3)
    """

    channel: int = field(default=NONE, metadata=meta(-1, 63))
    offset_v: float = 0.0
    tip_m_per_volt: float = 0.0          # 0 = uncalibrated (run refuses strain feedback)
    tip_per_curvature: float = field(default=ROTFLEX.tip_per_curvature, metadata=meta(0.0, 10.0, lo_open=True))
    max_offset_std_v: float = field(default=0.01, metadata=meta(0.0, 1.0, lo_open=True))


@dataclass(frozen=True)
class CurrentConfig:
    channel: int = field(default=NONE, metadata=meta(-1, 63))   # analog input
    amps_per_volt: float = 1.0           # QUBE analog input 0 reads amperes directly


@dataclass(frozen=True)
class MotorConfig:
    preset: str = field(default="qube-servo3", metadata=meta(choices=tuple(MOTORS)))
    volt_limit: float = field(default=10.0, metadata=meta(0.0, 24.0, lo_open=True))
    # Optional overrides of the data-sheet preset.
    R_m: float | None = None
    k_t: float | None = None
    k_m: float | None = None
    K_g: float | None = None
    eta_g: float | None = None
    eta_m: float | None = None

    def params(self) -> MotorParams:
        return motor_with(self.preset, volt_limit=self.volt_limit, R_m=self.R_m, k_t=self.k_t,
                          k_m=self.k_m, K_g=self.K_g, eta_g=self.eta_g, eta_m=self.eta_m)


@dataclass(frozen=True)
class OutputConfig:
    motor_channel: int = field(default=0, metadata=meta(0, 63))        # analog output (volts)
    enable_channel: int = field(default=NONE, metadata=meta(-1, 63))   # digital output
    enable_active_high: bool = True
    set_digital_directions: bool = False   # Q2/Q8 DIO lines must be made outputs first
    led_channels: tuple[int, ...] = ()     # other outputs R, G, B (QUBE 11000-11002)
    led_running: tuple[float, float, float] = (0.0, 1.0, 0.0)
    led_stopped: tuple[float, float, float] = (1.0, 0.0, 0.0)
    fault_lines: tuple[int, ...] = ()      # digital inputs, high = fault (QUBE 0 amp fault, 2 stall)

    def validate(self) -> None:
        if self.led_channels and len(self.led_channels) != 3:
            raise ConfigError("outputs.led_channels must list 3 channels (R, G, B) or none")


@dataclass(frozen=True)
class WatchdogConfig:
    enabled: bool = True
    timeout_s: float = field(default=0.1, metadata=meta(0.002, 5.0))
    analog_expiration: bool = True         # ask the card for 0 V on expiry
    require_analog_expiration: bool = False  # refuse to run if the card cannot do it
    digital_expiration_state: Literal["low", "tristate"] = "low"   # Q8: tristate
    # More digital outputs to put in that state on expiry besides the enable line
    # (the Q8 series zeroes its analog outputs only with its DIO set to tristate).
    digital_channels: tuple[int, ...] = ()


@dataclass(frozen=True)
class PacingConfig:
    default: Literal["hardware", "realtime", "software"] = "hardware"   # "software": the old word for realtime
    clock: str = field(default="HARDWARE_CLOCK_0", metadata=meta(choices=CLOCKS))
    # "overwrite": a late loop gets the newest sample and lost samples are
    # counted (skip ahead, like the realtime pacer); "error": the card's
    # default, a late loop is a fatal QERR_BUFFER_OVERFLOW.
    overflow_mode: Literal["overwrite", "error"] = "overwrite"
    samples_in_buffer: int = field(default=0, metadata=meta(0, 1 << 20, doc="0 = automatic"))
    rate_min_hz: float = field(default=1.0, metadata=meta(0.0, lo_open=True))
    rate_max_hz: float = field(default=2000.0, metadata=meta(0.0, lo_open=True))

    def buffer_samples(self, rate_hz: float, watchdog_timeout_s: float) -> int:
        if self.samples_in_buffer:
            return self.samples_in_buffer
        if self.overflow_mode == "overwrite":
            return 1          # the buffer only ever holds the freshest sample
        return max(2, math.ceil(rate_hz * watchdog_timeout_s) + 1)


@dataclass(frozen=True)
class FakeConfig:
    """The fake card's hidden truth (provider = "fake" only): sensor constants
    that differ from the profile's nominal ones so calibration has something
    to find, and where the fake leaves its final state."""

    state_file: str = ""                 # JSON written on close/exit ("" = none)
    strain_offset_v: float = 0.0
    strain_tip_m_per_volt: float = 0.01
    strain_noise_v: float = field(default=0.0, metadata=meta(0.0, 1.0))
    pot_offset_v: float = 0.0
    seed: int = 0
    sim: dict = field(default_factory=dict)   # passed to sim_backend's model (its own keys)


@dataclass(frozen=True)
class Profile:
    name: str
    description: str = ""
    link_length_m: float = field(default=ROTFLEX.L, metadata=meta(0.0, 5.0, lo_open=True))
    card: CardConfig = field(default_factory=CardConfig)
    hub: HubConfig = field(default_factory=HubConfig)
    speed: SpeedConfig = field(default_factory=SpeedConfig)
    strain: StrainConfig = field(default_factory=StrainConfig)
    current: CurrentConfig = field(default_factory=CurrentConfig)
    motor: MotorConfig = field(default_factory=MotorConfig)
    outputs: OutputConfig = field(default_factory=OutputConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    pacing: PacingConfig = field(default_factory=PacingConfig)
    fake: FakeConfig = field(default_factory=FakeConfig)
    notes: str = ""

    def validate(self) -> None:
        if self.pacing.rate_min_hz > self.pacing.rate_max_hz:
            raise ConfigError("pacing.rate_min_hz must not exceed pacing.rate_max_hz")
        if self.card.provider == "sdk" and self.fake != FakeConfig():
            raise ConfigError("[fake] settings need card.provider = 'fake'")


def profile_names() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_profile(rig: str, overrides: dict | None = None) -> Profile:
    """A profile by name (shipped) or by path to a TOML file, with optional
    overrides (a nested table merged over the file)."""
    path = Path(rig)
    if path.suffix != ".toml":
        path = PROFILE_DIR / f"{rig}.toml"
        if not path.exists():
            near = [n for n in profile_names() if rig in n] or \
                difflib.get_close_matches(rig, profile_names(), n=2, cutoff=0.5)
            hint = f" (did you mean {' or '.join(near)}?)" if near else ""
            raise ConfigError(f"unknown Quanser rig profile {rig!r}{hint}; available: "
                              f"{', '.join(profile_names())} (or give a path to a .toml profile)")
    data = read_toml_file(path, "rig profile")
    data.setdefault("name", path.stem)
    if overrides:
        data = _merge(data, overrides)
    return from_mapping(Profile, data, where="profile")


def apply_calibration(profile: Profile, cal: Calibration) -> Profile:
    hub, strain = profile.hub, profile.strain
    if cal.pot_offset_v is not None:
        hub = replace(hub, pot_offset_v=cal.pot_offset_v)
    if cal.strain_offset_v is not None:
        strain = replace(strain, offset_v=cal.strain_offset_v)
    if cal.strain_tip_m_per_volt is not None:
        strain = replace(strain, tip_m_per_volt=cal.strain_tip_m_per_volt)
    return replace(profile, hub=hub, strain=strain)
