"""The project's own error types: every failure a user can cause is one of these."""


class GaacError(Exception):
    """Base of every error gaac raises on purpose (bad input, bad files, numeric faults)."""


class ConfigError(GaacError, ValueError):
    """A configuration value, preset name or environment id that is not accepted."""


class ArtifactError(GaacError, ValueError):
    """A run folder or file that is missing, corrupted, truncated or of another format."""


class NumericalError(GaacError, ArithmeticError):
    """NaN or inf met during training."""
