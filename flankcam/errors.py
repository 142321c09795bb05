"""One exception tree for flankcam.

Every error a user can cause is a :class:`FlankcamError`; the CLI maps each class to an exit
code and prints its message as one line on stderr (a traceback only with ``--debug``).
Messages name the thing at fault (file and line, argument, key), what was received and what
is allowed.
"""

from __future__ import annotations


class FlankcamError(Exception):
    """Base of every error flankcam raises on purpose."""

    exit_code = 2


class UsageError(FlankcamError):
    """A command-line argument or option value is invalid."""

    exit_code = 2


class InputError(FlankcamError):
    """An input file cannot be read or its content is invalid."""

    exit_code = 2


class CloudFormatError(InputError):
    """A point-cloud file is malformed.

    Parameters
    ----------
    path : str
        File at fault.
    problem : str
        What is wrong, in words.
    line : int, optional
        1-based line number in the file where the problem is, when known.
    """

    def __init__(self, path, problem, line=None):
        self.path = str(path)
        self.problem = problem
        self.line = line
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")


class TooFewPointsError(InputError):
    """A stage got fewer points than it needs."""


class FilterError(FlankcamError):
    """The filtering stage cannot proceed with the given points or parameters."""

    exit_code = 3


class RecognitionError(FlankcamError):
    """The recognition stage failed (not a verdict: a 'not ruled' face is a result)."""

    exit_code = 3


class ToolpathError(FlankcamError):
    """Tool positioning failed (e.g. an optimiser station failed)."""

    exit_code = 3


class PostError(FlankcamError):
    """A post-processor definition is invalid or the path cannot be posted on the machine."""

    exit_code = 2


class MissingDependencyError(FlankcamError):
    """An optional or platform-limited dependency (e.g. opencamlib) is not installed."""

    exit_code = 2


class OutputError(FlankcamError):
    """An output file cannot be written."""

    exit_code = 2


class NotRuledError(FlankcamError):
    """The face is not a ruled surface, so it cannot be flank milled (``plan`` without
    ``--fallback 3axis``). Its own exit code: the run did what it should, the part does not fit.
    """

    exit_code = 5
