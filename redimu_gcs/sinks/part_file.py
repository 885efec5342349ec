"""A text file written under a temporary name and renamed into place when whole.

Every CSV the tool writes (the export, the fault events) goes to PATH.part first and is
renamed to PATH by `close()`: a file under the final name is always whole. A run that is
killed, or a disk that fails, leaves PATH.part, readable up to its last flush.
"""

from __future__ import annotations

import os

from redimu_gcs.records.batch import InputError


class PartFile:
    """PATH.part open for writing (text, newline=""); `close()` renames it to PATH."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        self.part = self.path + ".part"
        self.file = open(self.part, "w", newline="")  # noqa: SIM115 - closed in close()

    @property
    def closed(self) -> bool:
        return self.file.closed

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        """Flush, close and rename into place (an OSError leaves PATH.part)."""
        if self.file.closed:
            return
        self.file.close()
        os.replace(self.part, self.path)

    def abandon(self) -> None:
        """Close without renaming: PATH.part keeps what was written (errors ignored: the
        disk may refuse the buffer's rest)."""
        try:
            self.file.close()
        except OSError:
            pass

    def discard(self) -> None:
        """Close and remove PATH.part (nothing worth keeping); PATH is left as it was."""
        self.abandon()
        try:
            os.remove(self.part)
        except OSError:
            pass

    def stopped(self, what: str, why: str) -> str:
        """The one line that says this file stopped, why, and what it keeps."""
        return f"{self.path}: {what} stopped: {why}; {self.part} keeps what was written before"


def why(exc: OSError) -> str:
    """An OSError as the few words a one-line message needs ("No space left on device")."""
    return exc.strerror or str(exc)


def write_whole(path: str, write) -> None:
    """Call `write(PartFile)` and rename into place; an OSError (a full disk) is an
    InputError naming the file and saying PATH.part keeps what was written."""
    try:
        out = PartFile(path)
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {why(exc)}") from None
    try:
        write(out)
        out.close()
    except OSError as exc:
        out.abandon()
        raise InputError(out.stopped("writing", why(exc))) from None
