"""Exceptions with messages that name the offending field and what was expected."""

from __future__ import annotations

__all__ = ["KinpriorInputError"]


class KinpriorInputError(ValueError):
    """Bad user input: a file, a column, a value or an argument. The CLI prints it on one line
    and exits 2.

    Attributes:
        field: the column, argument or file the problem is in (``None`` if not specific).
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field
