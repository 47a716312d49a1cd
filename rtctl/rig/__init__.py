"""The one rig model: link, motor drive, sensors, friction, gear; one file per rig.

    from rtctl.rig import load_rig
    rig = load_rig("rotflex")          # or a path to a rig file
    rig.link.EI, rig.drive.input_gain, rig.sensors.gauge.v_per_curvature

See docs/rig.md.
"""

from .files import DEFAULT_RIG, RIG_DIR, load_rig, rig_mapping, rig_names, rig_toml
from .link import CANTILEVER_BETA_L, LINK_EFFECT_KEYS, LINK_KEYS, Link
from .model import MOTOR_MODELS, TORQUE_SOURCE, Friction, Gauge, Gear, MotorSpec, Rig, Sensors
from .motor import MOTORS, MotorDrive, MotorParams, motor_with

__all__ = ["CANTILEVER_BETA_L", "DEFAULT_RIG", "Friction", "Gauge", "Gear", "LINK_EFFECT_KEYS", "LINK_KEYS", "Link", "MOTORS",
           "MOTOR_MODELS", "MotorDrive", "MotorParams", "MotorSpec", "RIG_DIR", "Rig", "Sensors",
           "TORQUE_SOURCE", "load_rig", "motor_with", "rig_mapping", "rig_names", "rig_toml"]
