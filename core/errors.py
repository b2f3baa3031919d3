"""The project's own error types.

Every error a user can cause with a file or a setting is raised as an ``SMPError``
subclass whose message names the file (or setting), where in it, and what was expected,
so front ends can show it as is instead of a traceback.
"""
from __future__ import annotations

from pathlib import Path


class SMPError(Exception):
    """Base class of every error the project raises on purpose."""


class DataError(SMPError, ValueError):
    """A data file (motion, dataset, checkpoint, recipe, config) is unusable.

    ``source`` is the file (or a label such as ``"<string>"``), ``where`` says where in it
    ("line 12", "frame 40", "field 'Frames'"), ``problem`` says what is wrong and what was
    expected.
    """

    def __init__(self, source: str | Path | None, problem: str, where: str | None = None):
        self.source = str(source) if source is not None else None
        self.where = where
        self.problem = problem
        parts = [p for p in (self.source, where) if p]
        prefix = ", ".join(parts)
        super().__init__(f"{prefix}: {problem}" if prefix else problem)


class ConfigError(SMPError, ValueError):
    """A setting (config key, CLI option, recipe field) has a bad name or value."""


class MismatchError(SMPError, ValueError):
    """Two artifacts that must agree do not (e.g. a prior for another character)."""
