"""Errors of the bag library (bagfile): one BagError family, each naming file and why."""


class BagError(Exception):
    """A bag could not be written or read; the message says which file and why."""


class BagNotFoundError(BagError):
    """The file does not exist (or is not a regular file)."""


class NotMcapError(BagError):
    """The file is not MCAP (wrong magic bytes, empty)."""


class BagExistsError(BagError):
    """The output file exists and overwriting was not asked for."""


class BagWriteError(BagError):
    """Writing failed (disk full, file too large, I/O error): the writer took no more.

    `errno` is the system's error number (ENOSPC, EFBIG, EIO, ...). `BagWriter.close`
    still ends the file for what it holds.
    """

    def __init__(self, message: str, errno_value: int) -> None:
        super().__init__(message)
        self.errno = errno_value


class DiskFullError(BagWriteError):
    """Too little room is left for the next chunk and the file's ending: stopped before it.

    Nothing was written for the message refused; the file can still be ended completely.
    """


class DefinitionNotFoundError(BagError):
    """No installed .msg file for a type (or its package is not in the ament index)."""


class UnknownTopicError(BagError):
    """A topic asked for is not in the bag."""


class TypeNotInstalledError(BagError):
    """A message type has no installed Python module (its package is not built/sourced)."""
