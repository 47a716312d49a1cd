"""Errors an operator sees as one line (the CLI prints `rtctl: error: <msg>`)."""


class RtctlError(Exception):
    """Base of every error meant for an operator: the message names the
    problem and the fix, in one line. The CLI prints it without a traceback."""


class ConfigError(RtctlError):
    """A config file, preset, scenario or CLI value is malformed or out of range."""


class PlantError(RtctlError):
    """A plant could not be opened, read or written (missing SDK, dead port...)."""


class SimulationDiverged(PlantError):
    """The simulator produced NaN/inf; the message carries the time and state."""


class SafetyTrip(RtctlError):
    """Raised inside the loop when the safety supervisor stops the run."""

    def __init__(self, reason: str, tick: int = -1):
        super().__init__(reason)
        self.reason = reason
        self.tick = tick
