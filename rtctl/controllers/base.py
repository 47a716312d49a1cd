"""The controller interface shared by HIFTC, BC and PDC."""

from __future__ import annotations

from abc import ABC, abstractmethod

from ..state import State

# Names of controller internals the loop records every tick (NaN where a
# controller has no such quantity). Order is the record's column order.
INTERNAL_NAMES = ("u_a", "u_fd", "zeta_d", "rho_hat", "h_hat", "mu1_hat", "mu2_hat", "p_norm")


class Controller(ABC):
    """reset(); step(state, t, dt) -> actuator command [N m]; internals.

    For HIFTC the command is v, the hysteresis-inverse output (9) that goes
    into the actuator path; u_fd (20) is an internal. BC and PDC command
    torque directly; it passes through the same actuator path.
    `dt` is the measured time since the previous step (feed it to every
    integrator and adaptive law), 0 on the first step.
    """

    name: str = "controller"
    # True: the run uses the model-free estimator (`[estimator] state = "filters"`)
    # whatever the config selects — an identification experiment must not see
    # the link through a filter built on the model it is there to identify.
    model_free_estimator: bool = False
    # Optional: a controller that defines this attribute gets it set by the loop
    # after every write — True if the torque it asked for was clipped (safety
    # saturation or slew limit, or the plant's own limit). Used for anti-windup.
    # actuator_saturated: bool

    @abstractmethod
    def reset(self) -> None: ...

    @abstractmethod
    def step(self, x: State, t: float, dt: float) -> float: ...

    def configure_loop(self, rate_hz: float, torque_limit_nm: float) -> None:
        """Optional: the loop's nominal rate and the torque limit the actuator
        really has (safety saturation). The runner calls it after construction;
        controllers that need neither ignore it. HIFTC uses the rate for
        overrun recovery (dt well above 1/rate)."""

    def internals(self, out: list) -> None:
        """Write the values of INTERNAL_NAMES into `out` (len == len(INTERNAL_NAMES)),
        NaN where not applicable. Called every tick: must not allocate much."""
        for i in range(len(INTERNAL_NAMES)):
            out[i] = float("nan")
