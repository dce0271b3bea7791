"""The project's exceptions, defined in one place.

Every error whose message names a config key derives from :class:`ConfigurationError`
(a :class:`ValueError`), so one ``except ConfigurationError`` catches them all and the CLI
reports them as config errors (exit code 2) instead of tracebacks. The modules that raise them
re-export them under their historical names (``from ddism_lab.plant import PlantError`` keeps
working).

Examples
--------
>>> issubclass(PlantError, ConfigurationError) and issubclass(PlantError, ValueError)
True
>>> isinstance(TooLargeError("x"), ConfigError)
True
>>> from ddism_lab.simulate import SimConfigError as S
>>> from ddism_lab.topology import TopologyError as T
>>> S is SimConfigError and T is TopologyError and S.__module__, T.__module__
('ddism_lab.simulate', 'ddism_lab.topology')
"""

from __future__ import annotations

__all__ = [
    "ConfigurationError",
    "ConfigError",
    "TooLargeError",
    "DataError",
    "DictionaryError",
    "ExpressionError",
    "ISMSettingsError",
    "ISSSettingsError",
    "PlantError",
    "SimConfigError",
    "TopologyError",
    "SimulationError",
    "CONFIG_ERRORS",
]


class ConfigurationError(ValueError):
    """Base of every error whose message names the config key at fault and the fix."""


class ConfigError(ConfigurationError):
    """A config value is wrong; the message names the key and how to fix it."""


class TooLargeError(ConfigError):
    """The configured size cannot fit in memory; the message carries the estimate."""


class DataError(ConfigurationError):
    """Bad data-collection settings (the ``data`` group)."""


class DictionaryError(ConfigurationError):
    """Bad dictionary specification (the ``dictionary`` group)."""


class ExpressionError(ConfigurationError):
    """An expression string that cannot be parsed or is not allowed."""


class ISMSettingsError(ConfigurationError):
    """Bad ISM settings (the ``ism`` group)."""


class ISSSettingsError(ConfigurationError):
    """Bad Theorem-2 SDP settings (the ``design`` group)."""


class PlantError(ConfigurationError):
    """Bad plant specification (the ``plant`` group)."""


class SimConfigError(ConfigurationError):
    """A simulation setting is wrong; the message names the key (``sim.<key>``) and the fix."""


class TopologyError(ConfigurationError):
    """Invalid interconnection data or topology parameters (the ``topology`` group)."""


class SimulationError(RuntimeError):
    """The simulation cannot run, e.g. a subsystem has no usable design (not a config error)."""


# Shown (and pickled) under the module that raises them and re-exports them, so tracebacks,
# doctests and pickles keep their historical names (ddism_lab.plant.PlantError, ...).
for _cls, _home in (
    (ConfigError, "ddism_lab.config"),
    (TooLargeError, "ddism_lab.config"),
    (DataError, "ddism_lab.data"),
    (DictionaryError, "ddism_lab.dictionary"),
    (ExpressionError, "ddism_lab.expressions"),
    (ISMSettingsError, "ddism_lab.design.ism"),
    (ISSSettingsError, "ddism_lab.design.iss"),
    (PlantError, "ddism_lab.plant"),
    (SimConfigError, "ddism_lab.simulate"),
    (TopologyError, "ddism_lab.topology"),
    (SimulationError, "ddism_lab.simulate"),
):
    _cls.__module__ = _home
del _cls, _home

#: Exceptions reported as config errors (one line, exit code 2), not as tracebacks.
CONFIG_ERRORS: tuple[type[Exception], ...] = (ConfigurationError,)
