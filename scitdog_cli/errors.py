"""User-facing errors: one line, no traceback, a defined exit code."""


class ScitdogError(Exception):
    """An error the user can fix; printed as one line. ``exit_code`` is the process exit code."""

    exit_code = 1


class ConfigError(ScitdogError):
    """Invalid configuration or experiment file: names the file, the key path and what was expected."""

    exit_code = 2

    def __init__(self, file: str, key: str, expected: str):
        self.file, self.key, self.expected = str(file), key, expected
        super().__init__(f"{self.file}: {key}: {expected}")


class SimulationDiverged(ScitdogError):
    """The simulation produced NaN or a runaway state."""

    exit_code = 3


class HardwareFault(ScitdogError):
    """A latched hardware fault ended the run (motors were stopped)."""

    exit_code = 4


class UnknownName(ScitdogError):
    """An experiment, controller or group name that the configs do not define (bad input)."""

    exit_code = 2


class OperatorStop(ScitdogError):
    """The operator stopped the run (deadman released or unplugged, its heartbeat lost, or
    never held when the motors were to be enabled); the motors were stopped."""

    exit_code = 5
