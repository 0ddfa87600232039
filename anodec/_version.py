"""The package version, read once from the installed metadata (``pyproject.toml`` holds the only copy)."""

from __future__ import annotations

__all__ = ["__version__"]


def _read_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("anodec")
    except PackageNotFoundError:  # an uninstalled source tree: read pyproject.toml beside the package
        import re
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        try:
            match = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.M)
        except OSError:
            match = None
        return match.group(1) if match else "0+unknown"


__version__: str = _read_version()
