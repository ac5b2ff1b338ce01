"""Results files written whole or not at all.

Every results file of the package (``summary.json``, the CSV files, ``compare.json``,
``safety.json``, ``model.json``, records, figures, replay pages) is written to a
temporary name beside its target, flushed to disk, and renamed over it with
``os.replace`` (atomic within one file system on POSIX and Windows): a process killed
at any moment leaves the old file or the new one, never part of one. The temporary
name keeps the target's suffix (``.summary.<token>.tmp.json``) so that writers that
pick a format from it (matplotlib, ``numpy.savez``) behave as for the target; a kill
between the write and the rename can leave such a hidden file behind, never a
damaged target. :func:`atomic_folder` does the same for a folder (an RLlib
checkpoint): written under a temporary name, then renamed over the old one.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_folder", "atomic_path", "atomic_write_bytes", "atomic_write_text"]


def _temp_name(path: Path, kind: str = "tmp") -> Path:
    """``.<stem>.<pid>.<hex>.<kind><suffix>`` beside ``path``."""
    token = f"{os.getpid()}.{secrets.token_hex(4)}"
    return path.with_name(f".{path.stem}.{token}.{kind}{path.suffix}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - not possible on some platforms
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; renamed over ``path`` when
    the block ends without an exception, removed when it raises.

    Example::

        with atomic_path(out / "top_view.png") as tmp:
            fig.savefig(tmp, dpi=150)
    """
    target = Path(path)
    if not target.parent.is_dir():
        raise ValueError(
            f"cannot write {str(target)!r}: no folder {str(target.parent)!r}"
        )
    tmp = _temp_name(target)
    try:
        yield tmp
        if not tmp.exists():
            raise RuntimeError(f"nothing was written to the temporary file of {target}")
        with open(tmp, "rb+") as f:  # the bytes on disk before the rename
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(target.parent)


@contextlib.contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """A temporary folder path to write ``path``'s new content into (the block
    creates it); when the block ends without an exception an older ``path`` is moved
    aside, the new folder renamed to ``path`` and the old one removed; when it raises,
    the temporary folder is removed. A kill leaves the old folder or the new one under
    ``path`` (and at most hidden ``.tmp`` / ``.old`` folders beside it)."""
    target = Path(path)
    if not target.parent.is_dir():
        raise ValueError(
            f"cannot write {str(target)!r}: no folder {str(target.parent)!r}"
        )
    tmp, old = _temp_name(target), None
    try:
        yield tmp
        if not tmp.is_dir():
            raise RuntimeError(f"nothing was written to the folder of {target}")
        if target.exists():
            old = _temp_name(target, "old")
            os.replace(target, old)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    _fsync_dir(target.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``Path(path)``."""
    target = Path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return target


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns ``Path(path)``."""
    return atomic_write_bytes(path, text.encode(encoding))
