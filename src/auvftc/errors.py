"""The package's one exception hierarchy.

Every error raised on purpose by auvftc derives from :class:`AuvftcError` *and* from the
builtin that matches its meaning, so callers can catch either.
"""


class AuvftcError(Exception):
    """Base class of every error auvftc raises on purpose."""


class ConfigError(AuvftcError, ValueError):
    """A configuration value (TOML file, FMU parameter, scenario key) is invalid.

    The message names the key and says what is allowed.
    """


class ModelFileError(ConfigError, FileNotFoundError):
    """A file named in a configuration (vehicle model, scenario, FMU) does not exist."""


class InputError(AuvftcError, ValueError):
    """A run-time input (tau, y, x_hat, ...) is not finite or has the wrong shape."""


class NumericalError(AuvftcError, ArithmeticError):
    """A computation produced a non-finite value (e.g. a diverging prediction)."""


class SolverError(AuvftcError, RuntimeError):
    """An optimisation or estimation step could not produce a valid result."""
