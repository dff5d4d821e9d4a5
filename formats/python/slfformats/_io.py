"""Shared file helpers: display names, atomic output, bounded input."""

import os
import stat
import sys
import tempfile

from .errors import FormatError


def display_name(path):
    return "stdin" if path == "-" else str(path)


class AtomicOutput:
    """Writes to a temporary file beside `path` and renames it over `path`
    on commit, so an interrupted run never leaves a truncated file at the
    final name (the C++ OutputFile does the same). Path '-' is stdout."""

    def __init__(self, path):
        self.path = str(path)
        self._tmp = None
        if self.path == "-":
            self.stream = sys.stdout.buffer
            return
        directory = os.path.dirname(os.path.abspath(self.path))
        fd, self._tmp = tempfile.mkstemp(prefix="." + os.path.basename(self.path) + ".", suffix=".tmp",
                                         dir=directory)
        self.stream = os.fdopen(fd, "wb")

    @property
    def temp_path(self):
        """Where a writer that needs a path (OpenEXR) writes; None for stdout."""
        return self._tmp

    def write(self, data):
        self.stream.write(data)

    def commit(self):
        if self._tmp is None:
            self.stream.flush()
            return
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        os.chmod(self._tmp, 0o644 & ~_umask())
        os.replace(self._tmp, self.path)
        self._tmp = None

    def commit_written(self):
        """Commit after another library wrote temp_path itself (OpenEXR)."""
        os.chmod(self._tmp, 0o644 & ~_umask())
        os.replace(self._tmp, self.path)
        self._tmp = None

    def abort(self):
        if self._tmp is not None:
            try:
                if not self.stream.closed:
                    self.stream.close()
            finally:
                try:
                    os.unlink(self._tmp)
                except FileNotFoundError:
                    pass
                self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.commit()
        else:
            self.abort()
        return False


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_input(path, limit=None):
    """All bytes of a file or of stdin ('-'). With a limit, reads at most
    limit bytes (the caller knows how much a valid file can hold)."""
    name = display_name(path)
    try:
        if path == "-":
            stream = sys.stdin.buffer
            return stream.read() if limit is None else stream.read(limit)
        st = os.stat(path)
        if stat.S_ISDIR(st.st_mode):
            raise FormatError(f"{name}: is a directory")
        with open(path, "rb") as f:
            return f.read() if limit is None else f.read(limit)
    except OSError as e:
        raise FormatError(f"{name}: cannot read: {e.strerror}") from None


def regular_file_size(path):
    """Size of a regular file, or None for a pipe, stdin or a device."""
    if path == "-":
        return None
    try:
        st = os.stat(path)
    except OSError as e:
        raise FormatError(f"{display_name(path)}: cannot read: {e.strerror}") from None
    return st.st_size if stat.S_ISREG(st.st_mode) else None
