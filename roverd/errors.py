"""Exception tree of roverd: one base, one branch per layer, causes chained with ``from``."""

from __future__ import annotations


class RoverdError(Exception):
    """Base of every error roverd raises on purpose."""


class ConfigError(RoverdError):
    """A configuration file is missing, unreadable, or fails validation.

    The message always names the offending key (dotted path) and, where it
    applies, the allowed range.
    """


class ScenarioError(ConfigError):
    """A scenario file is invalid (a ConfigError, so callers may catch either)."""
