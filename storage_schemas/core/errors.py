"""The project's own exception types, raised at stage boundaries (docs/architecture.md, rule 12)."""

from __future__ import annotations


class GesturebotError(Exception):
    """Base class: the message says what happened, to which input, and what to do."""


class SchemaError(GesturebotError):
    """Rows do not match a table's declared schema."""


class InvariantError(GesturebotError):
    """Rows break a table's declared invariant (unique key, not-null, range, ...)."""


class InvalidIdError(GesturebotError):
    """An id that becomes a path component is unsafe (slash, '..', control characters)."""


class UnknownTableError(GesturebotError):
    """A table name that no storage schema declares."""


class ConfigError(GesturebotError):
    """A configuration file or value is invalid."""


class InputError(GesturebotError):
    """An input file or source cannot be used (missing, truncated, not a video, ...)."""


class StorageError(GesturebotError):
    """A table could not be read or committed (a missing version, commits that kept losing)."""
