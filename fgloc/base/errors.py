"""Typed errors of fgloc. Each names what was wrong and where (file, row, column) when it can."""

from __future__ import annotations


MESSAGE_LIMIT = 400  # characters: a message is read on a terminal, not scrolled through


def brief(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` cut to ``limit`` characters, keeping its start and its end (where the cause often is)."""
    if len(text) <= limit:
        return text
    head = (limit - 5) * 2 // 3
    return f"{text[:head]} ... {text[-(limit - 5 - head):]}"


class FglocError(Exception):
    """Base class of every error fgloc raises on purpose. Messages are kept to :data:`MESSAGE_LIMIT`."""

    def __str__(self) -> str:
        return brief(super().__str__())


class GeometryError(FglocError, ValueError):
    """A geometric computation has no valid answer (degenerate conic, no ellipse, ...)."""


class FlightFormatError(FglocError, ValueError):
    """A flight directory file is missing or malformed.

    ``file`` is the file's path, ``row`` the 1-based data row (the header is row 0) and ``column``
    the column or field name; any of them may be None when it does not apply.
    """

    def __init__(self, message: str, file: str | None = None, row: int | None = None, column: str | None = None):
        self.file, self.row, self.column = file, row, column
        where = ", ".join(
            part
            for part in (
                f"file {file}" if file is not None else None,
                f"row {row}" if row is not None else None,
                f"column {column!r}" if column is not None else None,
            )
            if part
        )
        super().__init__(f"{where}: {message}" if where else message)


class OutputExistsError(FglocError, FileExistsError):
    """An output folder is not empty and overwriting was not requested."""


class SimulationError(FglocError, RuntimeError):
    """The simulator was given an impossible scenario or diverged."""


class EstimationError(FglocError, RuntimeError):
    """An estimator could not produce an estimate (no measurements, divergence, ...)."""


class InconsistentFlightError(FglocError, ValueError):
    """The files of a flight do not fit together (time bases, units, camera): each is readable on its
    own, but an estimate from them would be garbage. ``files`` names the files involved."""

    def __init__(self, message: str, files: tuple[str, ...] = ()):
        self.files = tuple(files)
        super().__init__(message)


class OutputOverlapsInputError(FglocError, ValueError):
    """An output folder is, or holds, something the run reads: replacing it would destroy input."""


class OutputNotWritableError(FglocError, PermissionError):
    """An output folder cannot be created or written (read-only place, a file in the way)."""


class ImportSpecError(FglocError, ValueError):
    """An import spec (``fgloc import SPEC.yaml``) is malformed: ``file`` is the spec, ``field`` the
    dotted key that is wrong (e.g. ``imu.gyro.units``)."""

    def __init__(self, message: str, file: str | None = None, field: str | None = None):
        self.file, self.field = file, field
        where = ", ".join(part for part in (f"spec {file}" if file else None, f"field {field!r}" if field else None) if part)
        super().__init__(f"{where}: {message}" if where else message)


class SourceDataError(FlightFormatError):
    """A raw source file of an import (CSV export, bag, ULog, video) lacks what the spec asks for
    (a column, a topic, a stream) or holds values that do not fit the stated units; named as for
    :class:`FlightFormatError` (file, row, column; for a bag or log the column is ``topic:field``)."""


class CalibrationError(FglocError, ValueError):
    """A camera calibration cannot be done as asked: a board spec that does not parse, too few
    views with the board found, a source that holds no images, a camchain model fgloc lacks."""
