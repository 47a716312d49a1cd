"""Actuator-path wrappers (hysteresis, faults) composed like gymnasium.Wrapper.

    from rtctl.actuation.build import build_actuator_path, parse_fault_spec
    path = build_actuator_path(BoucWenParams(), "paper")   # faults(hysteresis(v))
"""
