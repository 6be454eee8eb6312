"""One exception tree for the whole project.

Every message names the bad value, where it came from (file, key, joint) and what was expected, so a
user can fix the input without reading a traceback. The CLI turns any ``GvhcError`` into one line on
stderr and exit status 2.
"""

from __future__ import annotations


class GvhcError(Exception):
    """Base of every error the project raises on purpose."""


class ConfigError(GvhcError, ValueError):
    """A config file or CLI value is malformed: names the file, the key and what was expected."""


class AssetError(GvhcError, FileNotFoundError):
    """A robot asset (MJCF, mesh) is missing or could not be fetched from its pinned package."""


class PolicyError(GvhcError, ValueError):
    """A policy file disagrees with its config (tensor names, shapes, joint names)."""


class BridgeError(GvhcError, RuntimeError):
    """A bridge could not start or lost its robot."""


class LogFormatError(GvhcError, ValueError):
    """A log file is not a GVHC MCAP log or is damaged beyond its last complete chunk."""
