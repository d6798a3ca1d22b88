"""A user's output folder written safely: only one they own and nobody else may write, files replaced
through a private temporary name (``os.replace``), never following a link planted in it."""

from __future__ import annotations

import fnmatch
import os
import stat
import tempfile
from pathlib import Path

from ferhal.errors import ConfigError


def prepare_dir(path: Path, what: str = "--out") -> Path:
    """Create ``path`` if needed (mode 0755) and check it is a real folder of this user that only they may write.

    Raises ConfigError naming the folder and what to do. Links are refused, not followed.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.mkdir(path, 0o755)
        except FileExistsError:
            pass
        st = os.lstat(path)
    except OSError as exc:
        raise ConfigError(f"cannot create {what} {path}: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode):
        raise ConfigError(f"{what} {path} is a symbolic link: give the folder itself")
    if not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"cannot create {what} {path}: it exists and is not a folder")
    if st.st_uid != os.getuid():
        raise ConfigError(f"{what} {path} belongs to user id {st.st_uid}, not to you: use a folder of your own")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ConfigError(f"{what} {path} is writable by other users (mode {stat.S_IMODE(st.st_mode):o}): "
                          f"run chmod go-w {path}, or use another folder")
    return path


def write_file(folder: Path, name: str, data: bytes, mode: int = 0o644) -> Path:
    """Write ``folder/name`` through a private temporary file and ``os.replace``: a link already there is
    replaced, never followed, and a reader never sees a half-written file."""
    if "/" in name or name in ("", ".", ".."):
        raise ValueError(f"not a plain file name: {name!r}")
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)  # O_EXCL: never a link
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), mode)
            fh.write(data)
        os.replace(tmp, folder / name)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return folder / name


def open_log(folder: Path, name: str) -> int:
    """A new private log file ``folder/name`` (replacing whatever was there, links included), opened for appending."""
    path = folder / name
    try:
        os.unlink(path)  # removes a planted link itself, never its target
    except FileNotFoundError:
        pass
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)


def remove_matching(folder: Path, patterns: tuple[str, ...]) -> list[str]:
    """Remove the entries of ``folder`` (files or links, never what links point to) whose names match; returns them."""
    gone = []
    for entry in os.scandir(folder):
        if any(fnmatch.fnmatchcase(entry.name, p) for p in patterns) and not entry.is_dir(follow_symlinks=False):
            os.unlink(entry.path)
            gone.append(entry.name)
    return sorted(gone)
