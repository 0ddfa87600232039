"""Where the paper reproduction finds its data and notebooks and writes its outputs.

The reproduction root is a checkout of this repository: a folder with ``notebooks/``, ``data/`` and a
``pyproject.toml`` of the project ``anodec``. It is found, in this order, from

1. the environment variable ``ANODEC_ROOT`` (``anodec reproduce --root DIR`` sets it);
2. the current working directory or one of its parents;
3. the folder above the imported package, when that is a checkout (a source tree on ``PYTHONPATH``).

An installed package (``pip install .``) has no data of its own: outside a checkout every function
here raises :class:`RootNotFoundError`, and nothing is ever written into ``site-packages``.
Figures, build outputs and the training cache go under the root unless ``ANODEC_FIGURES_DIR``,
``ANODEC_BUILD_DIR`` or ``ANODEC_CACHE_DIR`` say otherwise.

Only :mod:`anodec.paper` and the command line use these paths; the library proper takes explicit paths.
The module attributes ``REPO_ROOT``, ``DATA_DIR``, ``FIGURES_DIR``, ``BUILD_DIR``, ``CACHE_DIR`` and
``NOTEBOOKS_DIR`` are still there, resolved when read (not at import).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = [
    "ROOT_ENV",
    "RootNotFoundError",
    "is_root",
    "find_root",
    "repo_root",
    "data_dir",
    "figures_dir",
    "build_dir",
    "cache_dir",
    "notebooks_dir",
    "REPO_ROOT",
    "DATA_DIR",
    "FIGURES_DIR",
    "BUILD_DIR",
    "CACHE_DIR",
    "NOTEBOOKS_DIR",
]

#: environment variable naming the reproduction root
ROOT_ENV = "ANODEC_ROOT"


class RootNotFoundError(FileNotFoundError):
    """No checkout of the repository (``notebooks/`` + ``data/`` + ``pyproject.toml`` of ``anodec``) was found."""


def is_root(path: str | os.PathLike) -> bool:
    """True if ``path`` holds ``notebooks/``, ``data/`` and a ``pyproject.toml`` with ``name = "anodec"``."""
    path = Path(path)
    if not ((path / "notebooks").is_dir() and (path / "data").is_dir()):
        return False
    try:
        text = (path / "pyproject.toml").read_text(encoding="utf-8")
    except OSError:
        return False
    return re.search(r'^name\s*=\s*"anodec"\s*$', text, re.M) is not None


def _package_parent() -> Path:
    # the folder above the imported package: a checkout when it is imported from a source tree
    return Path(__file__).resolve().parents[2]


def find_root(start: str | os.PathLike | None = None) -> Path:
    """The reproduction root (see the module docstring for the search order).

    Parameters
    ----------
    start : path, optional
        Where the upward search begins (default the current working directory).

    Raises
    ------
    RootNotFoundError
        ``ANODEC_ROOT`` names no checkout, or none was found.
    """
    env = os.environ.get(ROOT_ENV, "")
    if env:
        root = Path(env).expanduser().resolve()
        if not is_root(root):
            raise RootNotFoundError(
                f"{ROOT_ENV}={env}: not a checkout of the anodec repository (expected notebooks/, data/ and a pyproject.toml with name \"anodec\")"
            )
        return root
    here = Path(start if start is not None else os.getcwd()).resolve()
    for folder in (here, *here.parents):
        if is_root(folder):
            return folder
    package_parent = _package_parent()
    if is_root(package_parent):
        return package_parent
    raise RootNotFoundError(
        f"the paper reproduction needs a checkout of the anodec repository (its data/ and notebooks/), and none was found "
        f"in {here} or above it; run from inside a checkout, pass --root DIR, or set {ROOT_ENV}=DIR"
    )


def repo_root() -> Path:
    """The reproduction root (:func:`find_root`)."""
    return find_root()


def data_dir() -> Path:
    """``<root>/data``: the committed raw data."""
    return find_root() / "data"


def notebooks_dir() -> Path:
    """``<root>/notebooks``."""
    return find_root() / "notebooks"


def _out(env: str, name: str) -> Path:
    value = os.environ.get(env, "")
    return Path(value) if value else find_root() / name


def figures_dir() -> Path:
    """``<root>/figures`` (or ``ANODEC_FIGURES_DIR``)."""
    return _out("ANODEC_FIGURES_DIR", "figures")


def build_dir() -> Path:
    """``<root>/build`` (or ``ANODEC_BUILD_DIR``)."""
    return _out("ANODEC_BUILD_DIR", "build")


def cache_dir() -> Path:
    """``<root>/cache`` (or ``ANODEC_CACHE_DIR``): the training cache."""
    return _out("ANODEC_CACHE_DIR", "cache")


# declared for type checkers; not bound, so that reading them goes through __getattr__ below
REPO_ROOT: Path
DATA_DIR: Path
FIGURES_DIR: Path
BUILD_DIR: Path
CACHE_DIR: Path
NOTEBOOKS_DIR: Path

_ATTRIBUTES = {
    "REPO_ROOT": repo_root,
    "DATA_DIR": data_dir,
    "FIGURES_DIR": figures_dir,
    "BUILD_DIR": build_dir,
    "CACHE_DIR": cache_dir,
    "NOTEBOOKS_DIR": notebooks_dir,
}


def __getattr__(name: str) -> Path:
    # the old constants, resolved when read so that importing never fails outside a checkout
    if name in _ATTRIBUTES:
        return _ATTRIBUTES[name]()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
