"""Repository paths of the paper reproduction, resolved from the package location (never from the working directory).

Only :mod:`anodec.paper` and the command line use them; the library proper takes explicit paths.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["REPO_ROOT", "DATA_DIR", "FIGURES_DIR", "BUILD_DIR", "CACHE_DIR", "NOTEBOOKS_DIR"]

REPO_ROOT = Path(__file__).resolve().parents[2]
DATA_DIR = REPO_ROOT / "data"
FIGURES_DIR = Path(os.environ.get("ANODEC_FIGURES_DIR", REPO_ROOT / "figures"))
BUILD_DIR = Path(os.environ.get("ANODEC_BUILD_DIR", REPO_ROOT / "build"))
CACHE_DIR = Path(os.environ.get("ANODEC_CACHE_DIR", REPO_ROOT / "cache"))
NOTEBOOKS_DIR = REPO_ROOT / "notebooks"
