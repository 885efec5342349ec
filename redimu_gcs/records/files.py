"""Input files: only regular files are read, so a FIFO or a device cannot hang a command or
grow its memory without bound (`/dev/zero`, `/dev/urandom`, a `mkfifo`)."""

from __future__ import annotations

import os
import stat

from redimu_gcs.records.batch import InputError

_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISDIR, "a directory"))


def input_file_size(path: str | os.PathLike, what: str = "recording",
                    limit: int | None = None) -> int:
    """The size in bytes of the regular file `path`, checked without opening it.

    InputError, one line naming the file, if it is missing, not a regular file, or larger
    than `limit` bytes (None: no limit)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{os.fspath(path)}: no such file") from None
    except OSError as e:
        raise InputError(f"{os.fspath(path)}: cannot read ({e.strerror or e})") from None
    for test, kind in _KINDS:
        if test(st.st_mode):
            raise InputError(f"{os.fspath(path)}: is {kind}, not a {what} file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{os.fspath(path)}: not a regular file, not a {what} file")
    if limit is not None and st.st_size > limit:
        raise InputError(f"{os.fspath(path)}: {st.st_size} bytes, larger than any {what} "
                         f"file ({limit} bytes at most)")
    return st.st_size
