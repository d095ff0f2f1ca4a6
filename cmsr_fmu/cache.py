"""The user's own cache directory of cmsr-fmu (built FMUs for sweeps, plate modes).

Location, first that applies: ``$CMSR_FMU_CACHE``; ``$XDG_CACHE_HOME/cmsr-fmu``;
``%LOCALAPPDATA%/cmsr-fmu/Cache`` on Windows; ``~/Library/Caches/cmsr-fmu`` on macOS;
``~/.cache/cmsr-fmu``.  Folders are created owner-only (0700).  On POSIX a folder that another
user owns, or that group or others may write, is refused with :class:`CacheError`: another
local user could otherwise plant an entry that the next run loads.  Entries are written into a
private folder inside the cache and moved into place atomically (``os.replace``), so readers
never see a half-written entry; each user of the cache verifies an entry's content before use.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import sys
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

ENV_VAR = "CMSR_FMU_CACHE"


class CacheError(OSError):
    """The cache directory cannot be used safely (names the folder and the reason)."""


def cache_root() -> Path:
    """The cache directory (not created here)."""
    explicit = os.environ.get(ENV_VAR)
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "cmsr-fmu"
    if sys.platform == "win32" and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"]) / "cmsr-fmu" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "cmsr-fmu"
    return Path.home() / ".cache" / "cmsr-fmu"


def _check_private(folder: Path) -> None:
    if os.name != "posix":
        return
    info = folder.stat()
    if info.st_uid != os.getuid():
        raise CacheError(f"cache folder {folder} belongs to another user (uid {info.st_uid}); set {ENV_VAR} to a "
                         "folder of your own")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise CacheError(f"cache folder {folder} is writable by other users (mode {stat.filemode(info.st_mode)}); "
                         f"run 'chmod go-w {folder}' or set {ENV_VAR} to a private folder")


def cache_dir(kind: str) -> Path:
    """The sub-folder ``kind`` of the cache, created owner-only; raises CacheError if it, or the
    cache root, is not private to this user."""
    root = cache_root()
    folder = root / kind
    for path in (root, folder):
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        _check_private(path)
    return folder


def private_workdir(kind: str) -> Path:
    """A new private folder inside ``cache_dir(kind)`` to write an entry into before moving it in."""
    return Path(tempfile.mkdtemp(prefix=".incoming-", dir=cache_dir(kind)))


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def cached_arrays(kind: str, key: Mapping[str, Any], compute: Callable[[], Mapping[str, np.ndarray]]
                  ) -> dict[str, np.ndarray]:
    """Arrays computed by ``compute()`` for ``key`` (JSON-able), kept across processes in
    ``cache_dir(kind)/<sha256 of key>.npz``.  An entry is used only if it holds exactly this key
    (read with ``allow_pickle=False``); a missing, damaged or foreign entry is recomputed and
    replaced.  If the cache folder cannot be used safely, the arrays are computed and not kept."""
    text = json.dumps(key, sort_keys=True)
    name = hashlib.sha256(text.encode()).hexdigest() + ".npz"
    try:
        folder = cache_dir(kind)
    except OSError:
        return dict(compute())
    entry = folder / name
    try:
        with np.load(entry, allow_pickle=False) as data:
            if str(data["__key__"]) == text:
                return {k: data[k] for k in data.files if k != "__key__"}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
        pass
    arrays = dict(compute())
    work = private_workdir(kind)
    try:
        np.savez(work / name, __key__=np.array(text), **arrays)
        os.replace(work / name, entry)
    except OSError:
        pass
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return arrays
