"""How a sampled signal is applied between samples: shared by :mod:`anodec.integration` and :mod:`anodec.kernels`."""

from __future__ import annotations

__all__ = ["HOLDS", "check_hold"]

#: ``"linear"``: linearly interpolated between samples (the paper's recipe);
#: ``"zoh"``: held over each sample period (zero-order hold, as a plant or a rig applies its input).
HOLDS = ("linear", "zoh")


def check_hold(hold: object, name: str = "hold") -> bool:
    """Whether ``hold`` asks for a zero-order hold; a ValueError naming ``name`` for anything but :data:`HOLDS`."""
    if not isinstance(hold, str) or hold not in HOLDS:
        raise ValueError(f"{name} must be one of {HOLDS}, got {hold!r}")
    return hold == "zoh"
