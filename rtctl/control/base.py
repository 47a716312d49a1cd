"""The controller interface shared by HIFTC, BC and PDC."""

from __future__ import annotations

from abc import ABC, abstractmethod

from ..core.interfaces import NO_FEEDBACK, Feedback, StepKernel
from ..core.signals import Signal
from ..core.state import State


class Controller(ABC):
    """reset(); step(state, t, dt) -> actuator command [N m]; declared signals.

    For HIFTC the command is v, the hysteresis-inverse output (9) that goes
    into the actuator path; u_fd (20) is an internal. BC and PDC command
    torque directly; it passes through the same actuator path.
    `dt` is the measured time since the previous step (feed it to every
    integrator and adaptive law), 0 on the first step. `fb` is what the last
    tick applied (`fb.saturated`: the torque asked for was clipped by the
    safety saturation or slew limit or the plant's own limit; for anti-windup).

    What a controller records is its class-level `signals` (rtctl.core.signals):
    each one read from the attribute of that name (or `Signal.attr`) after every
    tick, or all of them from `signal_values()` when it defines one (values in
    declared order; a compiled kernel's buffer). Nothing else to register: the
    record's columns, units, viewer plots and status line follow.
    """

    name: str = "controller"
    # the record column of what step() returns
    output = Signal("v_cmd", "controller output (HIFTC: v of (9); BC/PDC: N m)",
                    "the controller's command, into the actuator path", plot="/control",
                    label="v (controller output)")
    signals: tuple[Signal, ...] = ()
    # True: the run uses the model-free estimator (`[estimator] state = "filters"`)
    # whatever the config selects — an identification experiment must not see
    # the link through a filter built on the model it is there to identify.
    model_free_estimator: bool = False

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def step(self, x: State, t: float, dt: float, fb: Feedback = NO_FEEDBACK) -> float: ...

    def kernel(self) -> StepKernel | None:
        """The step as a compiled kernel the builder may fuse (rtctl.core.interfaces.StepKernel);
        None: a Python controller, run per block."""
        return None

    def configure_loop(self, rate_hz: float, torque_limit_nm: float) -> None:
        """The loop's nominal rate and the torque limit the actuator really has
        (safety saturation). The builder calls it after construction;
        controllers that need neither ignore it. HIFTC uses the rate for
        overrun recovery (dt well above 1/rate)."""
