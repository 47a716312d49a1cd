"""The blocks the loop wires, as declared interfaces (structural: `typing.Protocol`).

One tick, ros2_control style (rtctl.loop.control_loop):

    read:    m = plant.read()
    update:  x = estimator.update(m, t, dt)          (x.theta_d written by the reference block)
             v = controller.step(x, t, dt, feedback)
             τc = path.apply(v, t, dt);  τ = safety.limit(τc, x, k, dt)
    write:   applied = plant.write(τ);  estimator.input(applied);  feedback.update(τ, τc, applied)
    record:  the row the blocks' declared `signals` make (rtctl.core.signals) → sink.push(row)

Optional behaviour is declared, never probed: a class attribute or a method the
base class provides as a no-op (`Estimator.wants_input`, `Controller.configure_loop`,
`Plant.held_torque_nm`, `Controller.kernel` / `ActuatorStage.kernel` / `Estimator.kernel`:
a `StepKernel` or None). The concrete bases are `rtctl.core.plant.Plant`,
`rtctl.control.base.Controller`, `rtctl.actuation.base.ActuatorPath`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .signals import Signal


class Feedback:
    """What the last tick applied, handed to the controller's next step (data, not
    attributes poked into the controller). Reused: the loop updates it in place."""

    __slots__ = ("saturated", "applied_nm")

    def __init__(self) -> None:
        self.saturated = False       # the torque asked for was clipped (safety or the plant's limit)
        self.applied_nm = 0.0        # what the plant reports it delivered [N m]


NO_FEEDBACK = Feedback()             # a step outside a loop: nothing was clipped yet


class StepKernel:
    """A block's step as one compiled kernel over its own buffers, which the builder
    may fuse with its neighbours' into one compiled call (rtctl.loop.fused).

    `fn(S, G, *inputs) -> output` is the very function the block's own method calls
    (one copy of the logic; its inputs are the role's: a controller's
    (theta, theta_dot, z_tip, zpp0, theta_d, t, dt, saturated) -> command, an
    actuator stage's (u, t, dt) -> u, an estimator's (theta, strain_v, theta_dot,
    z_tip, t, dt, u) -> (flag, 8 outputs), see `Estimator`), compiled with a declared signature
    (`rtctl.core.jit.kernel`) and importable as `fn.__module__`.`fn.__name__`.
    S is the block's state (float64, changed in place by fn), G its parameters
    (float64, read only). `rehome(S, G)` copies both into the given buffers (views
    of the fused call's two slabs) and makes the block use them from then on, so
    the per-block methods, the record and the fused call see one state. The block's
    recorded signals (its `signal_values()`) are the first `signals` entries of S.
    `check`: a second kernel on the same buffers that runs first in the tick, on the raw
    sample (the safety limit's sample checks, `Safety.kernel`), or None."""

    __slots__ = ("fn", "S", "G", "rehome", "signals", "check")

    def __init__(self, fn, S, G, rehome, signals: int = 0, check=None):
        self.fn, self.S, self.G, self.rehome, self.signals, self.check = fn, S, G, rehome, signals, check

    @property
    def name(self) -> str:
        f = getattr(self.fn, "py_func", self.fn)
        return f"{f.__module__}.{f.__name__}"


class PlantKernel:
    """A plant's read() and write() as compiled kernels over its own buffers, which the
    builder may put first and last in the fused tick (rtctl.loop.fused.FusedTick): one
    compiled call a tick for read -> update -> write.

    `sample(A, w, P) -> (flag, then `fields`: the Measurement's, with its t and seq)`
    and `apply(P, tau) -> (torque_nm, volts, saturated)` are the very kernels read() and
    write() call (flag 1.0: a sample; anything else: that tick goes to the plant's
    read() in Python); A is read only, w and P its state, `sizes` (len w, len P) long.
    `rehome(buf)` -> A once the plant is open on the kernels' path: w and P copied into
    buf (a view of the fused call's slab) and used from there on; else None (per block).
    `sync()` -> the Measurement, as the kernels left P (a tick that goes back to Python,
    the end of the run). `resume()`: the Python path of a sample() that did not sample
    (after it, sample() samples; or it raises, as read() would)."""

    __slots__ = ("sample", "apply", "sizes", "rehome", "sync", "resume", "fields")

    def __init__(self, sample, apply, sizes: tuple[int, int], rehome, sync, resume, fields: tuple[str, ...]):
        self.sample, self.apply, self.sizes, self.rehome = sample, apply, sizes, rehome
        self.sync, self.resume = sync, resume
        self.fields = fields          # sample()'s outputs after its flag: Measurement fields ("_": none)

    @property
    def names(self) -> tuple[str, str]:
        """The two kernels as module.name (what the generated tick imports)."""
        return tuple(f"{getattr(f, 'py_func', f).__module__}.{getattr(f, 'py_func', f).__name__}"
                     for f in (self.sample, self.apply))


@runtime_checkable
class Estimator(Protocol):
    """Raw sample → the State the controller sees (θ, θ̇, z(L), z''(0) ...)."""

    state: object                         # the reused State update() returns
    state_signals: tuple[Signal, ...]     # recorded from the State
    signals: tuple[Signal, ...]           # recorded from the estimator itself
    wants_input: bool                     # True: input(applied) after every write
    model_based: bool                     # True: the state comes through a model of the rig (the
                                          # safety supervisor cross-checks it against the sensors)
    sources: dict                         # what each estimate comes from (for the summary)

    def reset(self) -> None:
        """Forget everything: the next update is a first sample."""

    def update(self, m, t: float, dt: float):
        """Args: m the plant's Measurement; t its time since the first sample [s];
        dt the measured step (0 on the first tick). Returns the reused State."""

    def input(self, applied) -> None:
        """Args: applied, the plant's Applied of this tick (only if wants_input)."""

    # optional (rtctl.loop.fused.tick_chain; without it: the per-block path):
    # kernel() -> StepKernel | None, fn(S, G, theta, strain_v, theta_dot, z_tip, t, dt, u) ->
    # (flag, theta, theta_dot, z_tip, z_tip_dot, zpp0, zpp0_dot, nis, extra), the very
    # kernel update() calls: flag 1.0 = this tick is done (else S is untouched and update()
    # finishes it in Python); OUTPUTS, where the 8 values go ("x.<State field>", "est.<attr>",
    # "_"); u, the input the kernel takes (what input() stored).
    # prepare_stalls(periods) -> None: a real-time run calls it before the plant opens, so a step
    # of up to that many periods (a host stall) costs the tick it ends no design work.


@runtime_checkable
class Reference(Protocol):
    """θ_d: the set-point the run was given (rtctl.control.reference.SetPoint)."""

    signals: tuple[Signal, ...]
    theta_d: float

    def write(self, x) -> None:
        """Args: x, the reused State the estimator fills; sets x.theta_d (once, before the run)."""


@runtime_checkable
class Controller(Protocol):
    """State → command; its internals are its declared `signals`."""

    name: str
    output: Signal
    signals: tuple[Signal, ...]
    model_free_estimator: bool            # True: force the filters estimator (identification)

    def reset(self) -> None:
        """Initial state of every integrator and adaptive law."""

    def configure_loop(self, rate_hz: float, torque_limit_nm: float) -> None:
        """Args: the loop's nominal rate [Hz], the actuator's real torque limit [N m]."""

    def step(self, x, t: float, dt: float, fb: Feedback) -> float:
        """Args: x the State; t [s]; dt the measured step [s] (0 first);
        fb what the last tick applied. Returns the command (HIFTC: v of (9), else N m)."""

    def kernel(self) -> StepKernel | None:
        """The step as a compiled kernel (fn(S, G, theta, theta_dot, z_tip, zpp0, theta_d,
        t, dt, saturated) -> command), or None (a Python controller: the per-block path)."""


@runtime_checkable
class ActuatorStage(Protocol):
    """One stage of the actuator path (injected hysteresis, faults): wraps the inner one."""

    signals: tuple[Signal, ...]           # read from the stage's attributes after every tick

    def apply(self, u: float, t: float, dt: float) -> float:
        """Args: u the command into the path; t, dt as the controller's. Returns the torque out."""

    def reset(self) -> None:
        """The stage's own initial state (and the inner path's)."""

    def stages(self) -> tuple:
        """Every stage of the chain, innermost first (the record's column order)."""

    def kernel(self) -> StepKernel | None:
        """This stage's own step (not the inner path's) as a compiled kernel
        (fn(S, G, u, t, dt) -> u), `IDENTITY` for a stage that passes u through,
        or None (no kernel: the per-block path)."""


IDENTITY = StepKernel(None, None, None, None)   # a stage with nothing to compute (the direct path)


@runtime_checkable
class Safety(Protocol):
    """Latched trips and the last word on the torque."""

    output: Signal
    tripped: bool

    def check_sample(self, m, k: int, missed: int, plant_stop: str | None) -> bool:
        """Args: the sample, its grid index, periods missed, the plant's stop reason.
        Returns True if the controller may run on it."""

    def limit(self, tau: float, x, k: int, dt: float) -> float:
        """Args: the commanded torque, the State, the tick, dt. Returns the torque to write."""

    def trip(self, reason: str, k: int, detail: str = "") -> None:
        """Latch a stop (the first reason is kept)."""

    # optional (rtctl.loop.fused.tick_chain; without it: the per-block path):
    # kernel() -> StepKernel | None: fn(S, G, tau, theta, theta_dot, z_tip, zpp0, nis, k, dt) ->
    # (code, tau) the very kernel limit() calls, check(S, G, seq, t, theta, strain_v, missed, k)
    # -> code the one check_sample() calls after its flags (tripped, e-stop, the plant's stop);
    # code 0 = OK (check: 1 = OK, nothing more checked), else a trip that sample_trip(code, m, k)
    # / limit_trip(code, tau, x, k) latch with its detail.


@runtime_checkable
class Pacer(Protocol):
    """When the next tick starts: host deadlines, the device clock, or lockstep."""

    mode: str                             # "realtime" | "hardware" | "lockstep" | "paced"
    has_deadlines: bool
    k: int                                # grid index of the tick about to run

    def start(self) -> None:
        """Before the first wait."""

    def wait(self) -> int:
        """Block until the next tick. Returns the periods skipped (overrun)."""


@runtime_checkable
class Sink(Protocol):
    """Where rows go besides the record (telemetry); never blocks a real-time loop."""

    def push(self, row) -> None:
        """Args: row, the tick's float64 row (copy what you keep)."""

    def event(self, tick: int, t: float, level: str, text: str) -> None:
        """A text event at a tick."""

    wants_profiles: bool            # the sink draws beam profiles (off: the loop never samples them)

    def profile_due(self, t: float) -> bool:
        """Returns: True when the sink wants a beam profile at plant time `t` (its own rate)."""

    def profile(self, t: float, y, z) -> None:
        """A beam profile z(y) at plant time `t` (copy what you keep)."""

    def close(self, give_up=None) -> dict:
        """Flush and stop. Returns counters for the summary."""
