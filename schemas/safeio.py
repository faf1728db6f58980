"""Safe file I/O: exclusive temporaries, atomic replacement, advisory locks, bounded reads.

* :func:`create_temp` makes a new temporary file beside its target with
  ``O_CREAT | O_EXCL | O_NOFOLLOW`` and a random name (``TARGET.<random>.partial``),
  so it never opens a file that already exists — a symlink planted at a
  predictable ``TARGET.partial`` is never followed — and two writers of one
  target never share a temporary.
* :func:`atomic_output` / :func:`write_text_atomic` write through such a
  temporary and ``os.replace`` it onto the target when complete (a failure
  deletes the temporary); the rename replaces a symlink at the target itself,
  never the file it points to.
* :func:`exclusive_lock` holds an ``fcntl.flock`` advisory lock on a lock file
  (created, never followed through a symlink, never truncated, left in place).
* :func:`read_regular_file` reads a file only if it is a regular file no larger
  than a limit: devices (``/dev/zero``), FIFOs and directories are refused
  without blocking.
"""

from __future__ import annotations

import errno
import os
import secrets
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from ballcal.schemas.errors import SchemaError

_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | os.O_CLOEXEC


def create_temp(target: str | Path) -> tuple[int, Path]:
    """Create a new empty temporary file in ``target``'s folder; (fd open for writing, path).

    The name is ``TARGET.<16 hex>.partial``; creation is exclusive, so an existing file
    or symlink of that name is never opened. Permissions follow the umask (0o666 & ~umask).
    Raises ``OSError`` when the folder is not writable or ``target`` is a directory.
    """
    target = Path(target)
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "Is a directory (give a file name)", str(target))
    for _ in range(100):
        tmp = target.with_name(f"{target.name}.{secrets.token_hex(8)}.partial")
        try:
            fd = os.open(tmp, _FLAGS, 0o666)
        except FileExistsError:
            continue
        return fd, tmp
    raise FileExistsError(f"{target}: could not create a unique temporary file")


@contextmanager
def atomic_output(target: str | Path, mode: str = "wb", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a unique temporary beside ``target``; on success rename it onto ``target``.

    ``mode``/``kwargs`` as for ``open`` (``"wb"`` or ``"w"`` with ``encoding=``). On any
    exception the temporary is deleted and the target is left as it was.
    """
    target = Path(target)
    fd, tmp = create_temp(target)
    try:
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(target: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``target`` through a unique temporary and a rename."""
    with atomic_output(target, "w", encoding="utf-8") as f:
        f.write(text)


def lock_path(target: str | Path) -> Path:
    """The advisory lock file of an output: ``TARGET.lock`` in the same folder."""
    target = Path(target)
    return target.with_name(target.name + ".lock")


@contextmanager
def exclusive_lock(
    path: str | Path, *, on_wait: Callable[[Path], None] | None = None
) -> Iterator[Path]:
    """Hold an exclusive ``flock`` on ``path`` (created if absent) for the ``with`` block.

    If another process holds it, ``on_wait(path)`` is called once and the call blocks
    until the lock is free. The lock file is opened without following a symlink and
    is neither truncated nor deleted (deleting it would race with other waiters).
    """
    import fcntl

    p = Path(path)
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | os.O_CLOEXEC
    try:
        fd = os.open(p, flags, 0o666)
    except OSError as exc:
        raise SchemaError(f"{p}: cannot open lock file: {exc.strerror}") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is not None:
                on_wait(p)
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield p
    finally:
        os.close(fd)  # releases the lock


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_regular_file(path: str | Path, what: str, max_bytes: int) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``max_bytes``.

    ``what`` names the file in errors (``rig file``, ``camera file``). Opening uses
    ``O_NONBLOCK`` so a FIFO cannot hang; the type and size are checked on the open
    descriptor (``fstat``) before reading, and at most ``max_bytes + 1`` bytes are read.
    Raises ``SchemaError`` naming the path and the problem, never showing the content.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError as exc:
        raise SchemaError(f"{p}: {what} not found") from exc
    except OSError as exc:
        raise SchemaError(f"{p}: cannot read {what}: {exc.strerror}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise SchemaError(f"{p}: cannot read {what}: {_kind(st.st_mode)}, not a regular file")
        if st.st_size > max_bytes:
            raise SchemaError(
                f"{p}: cannot read {what}: {st.st_size} bytes, more than the {max_bytes}-byte limit"
            )
        chunks: list[bytes] = []
        total = 0
        while total <= max_bytes:
            try:
                chunk = os.read(fd, max_bytes + 1 - total)
            except OSError as exc:
                raise SchemaError(f"{p}: cannot read {what}: {exc.strerror}") from exc
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:
            raise SchemaError(
                f"{p}: cannot read {what}: more than the {max_bytes}-byte limit (file grew)"
            )
        return b"".join(chunks)
    finally:
        os.close(fd)
