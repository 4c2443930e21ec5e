"""The project's own error types: every failure a user can cause is one of these."""


class GaacError(Exception):
    """Base of every error gaac raises on purpose (bad input, bad files, numeric faults)."""


class ConfigError(GaacError, ValueError):
    """A configuration value, preset name or environment id that is not accepted."""


class ArtifactError(GaacError, ValueError):
    """A run folder or file that is missing, corrupted, truncated or of another format."""


class NumericalError(GaacError, ArithmeticError):
    """NaN or inf met during training."""


class EnvironmentFault(GaacError, RuntimeError):
    """The environment's own code raised, or it returned a non-finite reward."""


class NoSpaceError(ArtifactError):
    """A file could not be written: the disk is full, or a quota or file-size limit is hit."""
