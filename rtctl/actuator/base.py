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

import math

# Names of actuator-path state the loop records every tick (NaN if absent).
PATH_STATE_NAMES = ("zeta", "u_f", "sigma", "bias", "fault_active")


class ActuatorPath:
    """The identity path (no injection). Base class of every wrapper."""

    _fast_values: bool | None = None     # every stage has write_values (found on first use)

    def apply(self, u: float, t: float, dt: float) -> float:
        return u

    def reset(self) -> None:
        pass

    def state(self, out: dict) -> None:
        """Fill `out` with this path's observable state (PATH_STATE_NAMES)."""

    @property
    def unwrapped(self) -> "ActuatorPath":
        return self

    def describe(self) -> str:
        return "direct"

    def write_values(self, out: list) -> None:
        """Fast path of `state`: write this chain's values into `out` by their
        index in PATH_STATE_NAMES (others untouched). A stage that overrides
        `state` must override this in the same class to keep the fast path;
        otherwise `state_values` falls back to `state(dict)`."""

    def state_values(self, out: list) -> None:
        """Write PATH_STATE_NAMES values into `out` (NaN where absent). Called
        every tick: through `write_values` when every stage provides it."""
        fast = self._fast_values
        if fast is None:
            fast = self._fast_values = _has_fast_values(self)
        if fast:
            out[:] = _NANS if len(out) == _N_STATE else _NANS[:len(out)]
            self.write_values(out)
            return
        d: dict = {}
        self.state(d)
        for i, k in enumerate(PATH_STATE_NAMES):
            out[i] = float(d.get(k, math.nan))


_NAN = math.nan
_N_STATE = len(PATH_STATE_NAMES)
_NANS = [_NAN] * _N_STATE


def _defining_class(cls: type, name: str) -> type | None:
    for c in cls.__mro__:
        if name in vars(c):
            return c
    return None


def _has_fast_values(path: ActuatorPath) -> bool:
    """True if every stage's `state` comes with a `write_values` of the same class."""
    p = path
    while p is not None:
        cls = type(p)
        owner = _defining_class(cls, "state")
        if owner is not None and "write_values" not in vars(owner):
            return False
        p = getattr(p, "inner", None)
    return True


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

    def state(self, out: dict) -> None:
        self.inner.state(out)

    def write_values(self, out: list) -> None:
        self.inner.write_values(out)

    @property
    def unwrapped(self) -> ActuatorPath:
        return self.inner.unwrapped

    def describe(self) -> str:
        return f"{type(self).__name__}({self.inner.describe()})"
