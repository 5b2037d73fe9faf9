"""Computed twin assets kept between runs: the convex decomposition of a mesh (V-HACD) takes
about a second per object and per process, and every trial, bench worker and test process
that builds a mesh object would pay it again. The pieces are V-HACD's own output, stored under
a key of everything they depend on (the mesh, the parameters, vhacdx's and trimesh's
versions), so a cached decomposition is the one a fresh run computes.

Where: ``$DAGRD_CACHE_DIR``, else ``$XDG_CACHE_HOME/dagrd``, else ``~/.cache/dagrd``. A file
that cannot be read is computed again and replaced; a directory that cannot be written is
left alone (the pieces are computed every time, as without a cache)."""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Callable

import numpy as np


def cache_dir() -> Path:
    if os.environ.get("DAGRD_CACHE_DIR"):
        return Path(os.environ["DAGRD_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "dagrd"


def _version(pkg: str) -> str:
    try:
        return version(pkg)
    except PackageNotFoundError:
        return "none"


def pieces_key(vertices: np.ndarray, faces: np.ndarray, **params) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, float).tobytes())
    h.update(np.ascontiguousarray(faces, np.int64).tobytes())
    h.update(repr(sorted(params.items())).encode())
    h.update(f"vhacdx {_version('vhacdx')} trimesh {_version('trimesh')}".encode())
    return h.hexdigest()[:32]


def cached_pieces(key: str, compute: Callable[[], tuple]) -> tuple:
    """``compute()``'s ``((vertices, faces), ...)`` from the cache, or computed and stored."""
    path = cache_dir() / f"pieces-{key}.npz"
    try:
        with np.load(path) as z:
            n = int(z["n"])
            return tuple((z[f"v{i}"], z[f"f{i}"]) for i in range(n))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):  # absent, unreadable, cut short
        pass
    pieces = compute()
    arrays = {"n": np.array(len(pieces))}
    for i, (v, f) in enumerate(pieces):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as out:
            np.savez(out, **arrays)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)  # whole or not at all: another process may be reading it
    except OSError:
        pass
    return pieces
