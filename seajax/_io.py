"""Writing a user's files safely: atomic files, atomic output directories, checks first.

Every file seajax writes goes through this module, so three promises hold everywhere:

- **Nothing partial.** A file is written to a temporary file in the same folder, flushed
  to disk and renamed over its target (`os.replace`); a reader sees the old file or the
  new one, never half of one. An output directory is built beside its target and swapped
  in whole.
- **Nothing of the user's destroyed.** `seajax reproduce --out DIR` replaces `DIR` only if
  it is empty or was written by seajax (it holds the marker file `.seajax-output`);
  a regular file, a directory of other files, the working directory or one of its
  parents, and a symbolic link are refused before any computation starts.
- **Checked before the work.** `check_output_file` and `check_output_dir` find a path that
  cannot be written (under a file, onto a directory, in a read-only folder) before a long
  computation, not after it; the CLI calls them first.

Files and directories get the permissions the user's umask gives (as `open` would), not
the owner-only mode of `tempfile`'s temporary files.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import shutil
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

__all__ = [
    "OUTPUT_MARKER",
    "OutputPathError",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_output_dir",
    "check_output_file",
    "write_output_dir",
]

OUTPUT_MARKER = ".seajax-output"
"""Name of the marker file in every output directory seajax writes."""


class OutputPathError(ValueError):
    """An output path that cannot or must not be written (the CLI exits with status 2)."""


_umask_lock = threading.Lock()


def _umask() -> int:
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_parent_writable(path: Path, what: str) -> None:
    """The folder that will hold `path` exists as a directory (or can be made) and takes a
    new entry. Probed by creating one, which is exact where permission bits are not (root,
    read-only mounts)."""
    anc = _nearest_existing(path.parent)
    if not anc.is_dir():
        raise OutputPathError(f"{what} `{path}`: `{anc}` is a file, not a directory")
    try:
        probe = tempfile.mkdtemp(prefix=".seajax-probe-", dir=anc)
    except OSError as e:
        raise OutputPathError(f"{what} `{path}`: cannot write in `{anc}` ({e.strerror})") from None
    os.rmdir(probe)


def check_output_file(path, *, what: str = "output file") -> Path:
    """Check that `path` can be written as a file; returns it as a `Path`.

    Raises `OutputPathError` (naming `what` and the path) if `path` is a directory, lies
    under a file, or its folder does not take new files.
    """
    path = Path(path)
    if str(path) == "" or path.name in ("", ".", ".."):
        raise OutputPathError(f"{what} `{path}` is not a file name")
    if path.is_dir():
        raise OutputPathError(f"{what} `{path}` is a directory; give a file name")
    _check_parent_writable(path, what)
    return path


def _is_seajax_dir(path: Path) -> bool:
    return (path / OUTPUT_MARKER).is_file()


def check_output_dir(path, *, what: str = "output directory") -> Path:
    """Check that `path` may be (re)placed by a seajax output directory; returns it
    absolute (not resolved through links).

    Allowed: a path that does not exist yet, an empty directory, or a directory that
    seajax wrote (it holds `OUTPUT_MARKER`). Refused with `OutputPathError`: a regular
    file, a symbolic link, any other directory, the working directory or one of its
    parents, and a folder that does not take new entries.
    """
    path = Path(os.path.abspath(path))
    if os.path.islink(path):
        raise OutputPathError(f"{what} `{path}` is a symbolic link; give the directory itself")
    if path.exists():
        if not path.is_dir():
            raise OutputPathError(
                f"{what} `{path}` is a file, not a seajax output directory; refusing to "
                "replace it (choose another --out)"
            )
        cwd = Path(os.path.abspath(os.getcwd()))
        if path == cwd or path in cwd.parents:
            raise OutputPathError(
                f"{what} `{path}` is the working directory or one of its parents; "
                "choose a new directory"
            )
        if not _is_seajax_dir(path) and any(path.iterdir()):
            raise OutputPathError(
                f"{what} `{path}` exists and was not written by seajax (it has no "
                f"`{OUTPUT_MARKER}` file); refusing to replace it: choose a new directory "
                "or remove this one yourself"
            )
    _check_parent_writable(path, what)
    return path


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` atomically (temporary file in the same folder, fsync,
    `os.replace`), with the umask's permissions; creates missing parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


# Linux's renameat2(RENAME_EXCHANGE) swaps two directories in one atomic step.
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _load_renameat2():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):  # pragma: no cover - not glibc >= 2.28
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _load_renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap the entries `a` and `b`; False where the system cannot."""
    if _renameat2 is None:  # pragma: no cover
        return False
    rc = _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: not on this file system
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap_two_renames(new: Path, target: Path) -> Path:
    """Fallback without an atomic exchange: old aside, new in place, the old one put back
    if anything (an interrupt included) stops it in between. Returns where the old went."""
    aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent)) / "prev"
    os.rename(target, aside)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(aside, target)
        os.rmdir(aside.parent)
        raise
    return aside.parent


def write_output_dir(path, fill: Callable[[Path], None], *, marker: dict | None = None) -> Path:
    """Build an output directory with `fill(tmp_dir)` and put it at `path` atomically.

    `path` is checked with `check_output_dir` first (and again just before the swap). The
    new directory gets `OUTPUT_MARKER` (a small JSON of `marker`) and the umask's
    permissions. An existing seajax directory at `path` is exchanged with the new one in
    a single atomic step where the system offers it (Linux `renameat2`), else by two
    renames that put the old one back if interrupted; the old one is then deleted. If
    `fill` fails, `path` is left as it was. Returns the absolute path.
    """
    path = check_output_dir(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        fill(tmp)
        info = {"written_by": "seajax", **(marker or {})}
        (tmp / OUTPUT_MARKER).write_text(json.dumps(info, indent=2) + "\n")
        check_output_dir(path)  # nothing else appeared there while we computed
        if os.path.lexists(path):
            if _exchange(tmp, path):
                _fsync_dir(path.parent)
                shutil.rmtree(tmp, ignore_errors=True)  # now the old output
                return path
            old = _swap_two_renames(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path
