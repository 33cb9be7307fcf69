"""Exceptions raised by cfpose.

Each derives from :class:`Error` and from the built-in exception a caller already catches, so
``except ValueError`` and ``except cfpose.Error`` both work. The message is the Rust error's
own: it names the file and the field.
"""


class Error(Exception):
    """Base of every exception cfpose raises for a failed operation."""


class InvalidError(Error, ValueError):
    """Content, settings or inputs that cannot work (a field that does not parse, an object
    id the weights do not know, a depth scale that puts every reading beyond 20 m)."""


class MissingFileError(Error, FileNotFoundError):
    """A file or folder that does not exist."""


class FileError(Error, OSError):
    """The file system refused otherwise (permissions, disk full)."""


class TorchError(Error, RuntimeError):
    """libtorch failed."""


class TrainingError(Error, RuntimeError):
    """A training run that diverged or cannot start or resume in its folder."""


# Shown as `cfpose.InvalidError` (where they are re-exported) rather than `cfpose._errors`.
for _cls in (Error, InvalidError, MissingFileError, FileError, TorchError, TrainingError):
    _cls.__module__ = "cfpose"
