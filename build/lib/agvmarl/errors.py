"""The project's error types. The CLI turns each into a one-line message, never a traceback."""

from __future__ import annotations


class AgvmarlError(Exception):
    """Base class of every error agvmarl raises on purpose (bad input, not bugs)."""


class ConfigError(AgvmarlError, ValueError):
    """An unknown configuration key, a value of the wrong type or out of range."""


class LayoutError(AgvmarlError, ValueError):
    """A malformed warehouse layout. The message names the file, the row and the column.

    Rows and columns are 1-based, like a text editor's; ``row``/``col`` are ``None`` when the
    problem belongs to the whole layout (e.g. too few charging cells).
    """

    def __init__(self, source: str, message: str, row: int | None = None, col: int | None = None):
        self.source = source
        self.row = row
        self.col = col
        self.problem = message
        where = source
        if row is not None:
            where += f":{row}"
            if col is not None:
                where += f":{col}"
        super().__init__(f"{where}: {message}")


class CheckpointError(AgvmarlError):
    """A checkpoint that is missing, truncated or from an incompatible configuration."""
