"""The two ways a simulation refuses to go on: bad input, and bad numbers."""


class ConfigError(ValueError):
    """A configuration value that cannot be simulated.

    The message is one line: the key, the value, and what would be accepted.
    """

    def __init__(self, key: str, value, accepted: str):
        self.key, self.value, self.accepted = key, value, accepted
        super().__init__(f"{key}={value!r}: {accepted}")


class SimulationError(RuntimeError):
    """A run that went numerically wrong (NaN/inf, or CFL not met), named by frame and stage."""

    def __init__(self, frame: int, stage: str, value, what: str):
        self.frame, self.stage, self.value = frame, stage, value
        super().__init__(f"frame {frame}, stage '{stage}': {what} (value {value})")
