"""Errors that cospec reports to a user as one clear line."""


class CospecError(Exception):
    """Base class of errors that the command line prints without a traceback."""


class ConfigError(CospecError, ValueError):
    """A configuration field or command-line argument is wrong; the message names it."""


class InputFileError(CospecError, ValueError):
    """An input file cannot be used: missing, unreadable, or not what it should hold.

    Every command reports such a file the same way: ``PATH: PROBLEM``, e.g.
    ``traces.npz: not a readable .npz archive (File is not a zip file)``.
    """

    def __init__(self, path: object, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


class MissingFileError(InputFileError, FileNotFoundError):
    """An input file that does not exist (also a FileNotFoundError)."""

    def __init__(self, path: object) -> None:
        super().__init__(path, "no such file")
        self.filename = str(path)

    def __str__(self) -> str:  # OSError would format errno and filename instead
        return f"{self.path}: {self.problem}"
