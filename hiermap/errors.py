"""Exception types of the core library: one base class, a few specific kinds.

Entry points (CLI commands, services) catch `HiermapError` once and turn it into a clear message.
"""


class HiermapError(Exception):
    """Base class of every error the library raises on purpose."""


class InputError(HiermapError):
    """Bad input data (a file, a frame, an image): the message names the field and the value."""


class ConfigError(HiermapError):
    """An invalid configuration value."""
