"""Actuator path: controller command → (injected) hysteresis → faults → torque.

Composition like `gymnasium.Wrapper`: each wrapper holds the one inside it and
transforms what the inner path produces, so

    path = FaultWrapper(HysteresisWrapper(ActuatorPath()), schedule)
    tau = path.apply(v, t, dt)      # tau = sigma(t) * H(v) + bias(t)   (14)

The same chain runs against the simulator and the real rig (on the rig, the
injected hysteresis/faults are deliberate test disturbances; the safety
supervisor still limits what reaches the motor).
"""

from __future__ import annotations

from ..core.interfaces import IDENTITY, StepKernel
from ..core.signals import Signal


class ActuatorPath:
    """The identity path (no injection). Base class of every wrapper.

    What a stage records is its class-level `signals`, read from the stage's
    attributes of those names after every tick (rtctl.core.signals); `stages()`
    lists the chain innermost first, the order of their record columns.
    """

    # the record column of what apply() returns (the whole chain's output)
    output = Signal("tau_cmd", "N m", "the command after the actuator path (hysteresis + faults)",
                    plot="/control", label="τ (after faults)")
    signals: tuple[Signal, ...] = ()

    def apply(self, u: float, t: float, dt: float) -> float:
        return u

    def reset(self) -> None:
        pass

    def kernel(self) -> StepKernel | None:
        """This stage's own step as a compiled kernel (rtctl.core.interfaces.StepKernel),
        IDENTITY (nothing to compute: the direct path), or None (run per block)."""
        return IDENTITY

    @property
    def unwrapped(self) -> "ActuatorPath":
        return self

    def stages(self) -> tuple["ActuatorPath", ...]:
        """Every stage of the chain, innermost first."""
        return (self,)

    def describe(self) -> str:
        return "direct"


class ActuatorWrapper(ActuatorPath):
    """A path stage that wraps an inner path."""

    def __init__(self, inner: ActuatorPath):
        self.inner = inner

    def apply(self, u: float, t: float, dt: float) -> float:
        return self.inner.apply(u, t, dt)

    def reset(self) -> None:
        self.inner.reset()
        self.reset_own()

    def reset_own(self) -> None:
        """Reset this stage's own state (the inner path is reset by reset())."""

    def kernel(self) -> StepKernel | None:
        return None              # a stage declares its kernel; a Python stage runs per block

    @property
    def unwrapped(self) -> ActuatorPath:
        return self.inner.unwrapped

    def stages(self) -> tuple[ActuatorPath, ...]:
        return self.inner.stages() + (self,)

    def describe(self) -> str:
        return f"{type(self).__name__}({self.inner.describe()})"
