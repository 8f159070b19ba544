"""Output files that never destroy an input or an existing recording, and never leave half a file behind.

::

    with OutputFile(args.output, option="-o", inputs=[args.input], force=args.force) as out:
        with LogWriter(out.path) as writer:    # out.path: a temporary file beside the target
            ...
    # on success the complete temporary file is renamed to the target; on any error it is removed, and an
    # OSError (ENOSPC, EACCES, EROFS, ...) becomes one OmnifuseError naming the target

The rules (docs/guarantees.md):

- an empty path is an error (``-o ''``);
- the target is compared with every input by device and inode after following links, and a target inside an
  input directory (a ROS 2 bag directory) is refused: an output never overwrites the log it is made from;
- a symlink is followed: the file it points to is written (replaced by rename), the link itself stays;
- an existing regular file is replaced only with ``force``;
- a character device (``/dev/null``, ``/dev/full``) or a FIFO is written into, never replaced: the output is
  staged in the system's temporary directory and copied into it when complete (no ``force`` needed: nothing
  recorded is lost); a directory, block device or socket is refused;
- output goes to a temporary file in the target's directory (same file system, so the rename is atomic), which
  is flushed to disk and renamed over the target only when complete.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

from omnifuse.errors import OmnifuseError

_COPY_BLOCK = 1 << 20


def write_error(path: str | Path, exc: OSError) -> OmnifuseError:
    """The one line for a failed write of ``path``."""
    reason = exc.strerror or (errno.errorcode.get(exc.errno, "") if exc.errno else "") or str(exc) or type(exc).__name__
    return OmnifuseError(f"{path}: cannot write: {reason}")


def _same_file(a: os.stat_result, b: os.stat_result) -> bool:
    return a.st_dev == b.st_dev and a.st_ino == b.st_ino


def check_output(path: str | Path | None, *, option: str, inputs: Iterable[str | Path] = (),
                 force: bool = False) -> Path | None:
    """The resolved target of an output option (links followed), or None when the option was not given.

    Raises :class:`OmnifuseError` for an empty path, a target that is (or lies inside) an input, an existing
    regular file without ``force``, a directory, block device or socket, or a missing parent directory."""
    if path is None:
        return None
    if str(path) == "":
        raise OmnifuseError(f"{option}: empty path; give a file name")
    given = Path(path)
    target = Path(os.path.realpath(given))
    for source in inputs:
        _refuse_input(given, target, Path(source), option)
    try:
        st = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OmnifuseError(f"{given}: cannot write: {exc.strerror or exc}") from None
    if st is None:
        if not target.parent.is_dir():
            raise OmnifuseError(f"{given}: cannot write: directory {target.parent} does not exist")
        return target
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        raise OmnifuseError(f"{given}: is a directory; {option} needs a file name")
    if stat.S_ISCHR(mode) or stat.S_ISFIFO(mode):
        return target
    if not stat.S_ISREG(mode):
        raise OmnifuseError(f"{given}: not a regular file (a block device or socket); refusing to write to it")
    if not force:
        raise OmnifuseError(f"{given}: already exists; pass --force to overwrite it")
    return target


def _refuse_input(given: Path, target: Path, source: Path, option: str) -> None:
    try:
        src_stat = os.stat(source)
    except OSError:
        return  # an input that does not exist is reported by its reader
    if stat.S_ISDIR(src_stat.st_mode):
        root = os.path.realpath(source)
        if os.path.commonpath([root, str(target)]) == root:
            raise OmnifuseError(f"{given}: {option} would write into the input directory {source}; choose a path "
                                "outside it")
        return
    try:
        out_stat = os.stat(target)
    except OSError:
        return
    if _same_file(out_stat, src_stat):
        raise OmnifuseError(f"{given}: {option} would overwrite the input {source} (the same file); choose another "
                            "name")


def is_special(path: Path) -> bool:
    """True for an existing character device or FIFO (written into, never replaced)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def _mode_for(target: Path) -> int:
    """The permissions of the file being replaced, else what ``open()`` would give a new file (0666 - umask)."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


class OutputFile:
    """One output being written; see the module docstring. ``path`` is where to write until the ``with`` ends.

    ``suffix`` is kept at the end of the temporary name (some writers choose their format by it)."""

    def __init__(self, path: str | Path, *, option: str, inputs: Iterable[str | Path] = (), force: bool = False,
                 suffix: str = "") -> None:
        target = check_output(path, option=option, inputs=inputs, force=force)
        assert target is not None
        self.given = Path(path)
        self.target = target
        self.special = is_special(target)
        import tempfile  # here: a replay without -o never needs it (start-up)

        directory = tempfile.gettempdir() if self.special else str(target.parent)
        try:
            fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + suffix, dir=directory)
        except OSError as exc:
            raise write_error(self.given, exc) from None
        os.close(fd)
        self.path = Path(name)
        self.committed = False

    def commit(self) -> None:
        """Put the complete output in place: rename it over a regular target, copy it into a device or FIFO."""
        try:
            if self.special:
                import shutil

                with open(self.path, "rb") as src, open(self.target, "wb") as dst:
                    shutil.copyfileobj(src, dst, _COPY_BLOCK)
                self.path.unlink(missing_ok=True)
            else:
                with open(self.path, "rb+") as written:
                    os.fsync(written.fileno())  # the data is on disk before the name points at it
                os.chmod(self.path, _mode_for(self.target))
                os.replace(self.path, self.target)
        except OSError as exc:
            self.discard()
            raise write_error(self.given, exc) from None
        self.committed = True

    def discard(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> OutputFile:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is None:
            self.commit()
            return
        self.discard()
        if isinstance(exc, OSError):
            raise write_error(self.given, exc) from None


class Outputs:
    """Several outputs of one command, committed together only when the whole command succeeded."""

    def __init__(self) -> None:
        self.files: list[OutputFile] = []

    def add(self, path: str | Path | None, *, option: str, inputs: Iterable[str | Path] = (), force: bool = False,
            suffix: str = "") -> Path | None:
        """The temporary path to write for ``path`` (None when the option was not given)."""
        if path is None:
            return None
        for other in self.files:  # two outputs into one device (-o /dev/null --rrd /dev/null) are fine
            if not other.special and check_output(path, option=option, force=True) == other.target:
                raise OmnifuseError(f"{path}: given for two outputs; choose different names")
        out = OutputFile(path, option=option, inputs=inputs, force=force, suffix=suffix)
        self.files.append(out)
        return out.path

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is None:
            try:
                for out in self.files:
                    out.commit()
            finally:
                for out in self.files:
                    if not out.committed:
                        out.discard()
            return
        for out in self.files:
            out.discard()
        if isinstance(exc, OSError):
            raise write_error(self.files[0].given if len(self.files) == 1 else
                              " / ".join(str(o.given) for o in self.files), exc) from None
