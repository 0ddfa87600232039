"""The package version, read once from the installed metadata (``pyproject.toml`` holds the only copy)."""

from __future__ import annotations

__all__ = ["__version__", "source_commit"]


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


def source_commit() -> str:
    """The git commit of the checkout this package runs from, for the tables a command writes: ```abc1234```, with
    ``(+ uncommitted changes)`` when tracked files differ from it, or ``unknown`` outside a git checkout."""
    import subprocess
    from pathlib import Path

    here = str(Path(__file__).resolve().parent)
    try:
        rev = subprocess.run(["git", "-C", here, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"`{rev}`" + (" (+ uncommitted changes)" if dirty else "")
