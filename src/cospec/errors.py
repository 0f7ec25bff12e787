"""Errors that cospec reports to a user as one clear line."""


class CospecError(Exception):
    """Base class of errors that the command line prints without a traceback."""


class ConfigError(CospecError, ValueError):
    """A configuration field or command-line argument is wrong; the message names it."""
