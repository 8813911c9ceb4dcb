"""Atomic file writes: a temporary file beside the target, renamed into place on success; a generated
block of a text file rewritten in place."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yields a temporary path beside ``target``; on success it replaces ``target`` atomically.

    On any exception the temporary file is removed and ``target`` is left untouched.
    """
    target = Path(target)
    remove_stale_temporaries(target)
    # The writer's pid is in the name, so that a later write can tell a dead writer's leftover
    # (SIGKILL runs no cleanup) from a live one's.
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temporaries(target: Path) -> list[Path]:
    """Removes temporary files that killed writers of ``target`` left beside it; returns them."""
    removed = []
    for tmp in Path(target).parent.glob(f".{Path(target).name}.*.tmp"):
        pid = tmp.name[len(Path(target).name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            if tmp.is_dir() and not tmp.is_symlink():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


@contextlib.contextmanager
def atomic_dir(target: Path) -> Iterator[Path]:
    """Yields a temporary folder beside ``target``; on success it takes ``target``'s place.

    On any exception the temporary folder is removed and ``target`` is left untouched. An existing
    ``target`` is moved aside first and removed after the new one is in place (a folder cannot be
    renamed over a non-empty one), so at no moment is neither there.
    """
    target = Path(target)
    remove_stale_temporaries(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700
    try:
        yield tmp
        if not target.exists():
            os.replace(tmp, target)
            return
        # Not named *.tmp: a writer killed between the two renames leaves the old folder here, never
        # removed by the stale-temporary sweep.
        aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".old", dir=target.parent))
        os.replace(target, aside / target.name)
        try:
            os.replace(tmp, target)
        except BaseException:
            os.replace(aside / target.name, target)
            raise
        shutil.rmtree(aside, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_text(target: Path, text: str) -> None:
    """Writes ``text`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_text(text)


def replace_block(path: Path, begin: str, end: str, text: str) -> None:
    """Rewrites the text between the markers ``begin`` and ``end`` of a file (the README), atomically.

    Raises:
        ValueError: the file lacks either marker.
    """
    path = Path(path)
    content = path.read_text()
    if begin not in content or end not in content:
        raise ValueError(f"{path} lacks the markers {begin!r} ... {end!r}")
    head, rest = content.split(begin, 1)
    _, tail = rest.split(end, 1)
    atomic_write_text(path, f"{head}{begin}\n{text}{end}{tail}")
