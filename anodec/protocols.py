"""The protocols of the public API: :class:`Rig` (what ANODEC needs from a plant, real or simulated)
and :class:`Controller` / :class:`ControllerRuntime` (what a controller offers a rig)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

__all__ = ["Rig", "RigLimits", "check_rig", "is_hardware_rig", "Controller", "ControllerRuntime", "PreviewRuntime"]


@runtime_checkable
class Rig(Protocol):
    """A sampled SISO plant that ANODEC can probe and control.

    Attributes
    ----------
    dt : float
        Sample period in seconds (0.01 for the paper's 100 Hz loop).
    u_min, u_max : float
        Feasible input range; every command is clipped to it.
    phi_min, phi_max : float
        Feasible output range (angles in rad for the pneumatic arm).

    Notes
    -----
    Timing convention: ``phi_0 = reset()`` is the angle at ``t_0``.
    ``phi_{k+1} = step(u_k)`` applies ``u_k`` on ``[t_k, t_{k+1})``
    (zero-order hold) and returns the angle measured at ``t_{k+1}``.
    """

    dt: float
    u_min: float
    u_max: float
    phi_min: float
    phi_max: float

    def reset(self) -> float:
        """Drive the plant to the saturated start state; return the first angle."""
        ...

    def step(self, u: float) -> float:
        """Apply ``u`` for one period; return the angle measured at its end."""
        ...


@runtime_checkable
class ControllerRuntime(Protocol):
    """A sampled controller in use: state reset, then one command per sample."""

    def reset(self) -> None:
        """Reset the controller state (start of a trial)."""
        ...

    def step(self, phi: float, reference: float) -> float:
        """Given the measured angle and the reference at ``t_k``, return the command ``u_k``."""
        ...


@runtime_checkable
class PreviewRuntime(ControllerRuntime, Protocol):
    """A runtime that sees the reference ahead: :func:`anodec.run_trial` calls ``plan(reference)`` after ``reset()``.

    The references this package tracks are planned trajectories, known before the trial; a
    controller with preview (:class:`anodec.feedforward.FeedforwardPI`) uses them. A runtime
    without ``plan`` works unchanged.
    """

    def plan(self, reference: Any) -> None:
        """Take the trial's whole reference (rad, one value per sample) before its first sample."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A controller design: ``runtime(dt)`` gives a fresh :class:`ControllerRuntime` at sample period ``dt``."""

    def runtime(self, dt: float) -> ControllerRuntime:
        """A runtime sampled at ``dt`` seconds."""
        ...


def check_rig(rig: Any) -> None:
    """Raise a clear error if ``rig`` does not satisfy :class:`Rig`.

    Parameters
    ----------
    rig : Rig or object
        The candidate plant.

    Raises
    ------
    TypeError
        If an attribute or method is missing.
    ValueError
        If ``dt <= 0``, ``u_min >= u_max`` or ``phi_min >= phi_max``, or a
        bound is not finite.
    """
    import math

    name = type(rig).__name__
    for attr in ("dt", "u_min", "u_max", "phi_min", "phi_max"):
        if not hasattr(rig, attr):
            raise TypeError(f"rig {name} has no attribute {attr!r}; a Rig needs dt, u_min, u_max, phi_min, phi_max")
        value = getattr(rig, attr)
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise TypeError(f"rig {name}.{attr} must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"rig {name}.{attr} must be finite, got {value!r}")
    for method in ("reset", "step"):
        if not callable(getattr(rig, method, None)):
            raise TypeError(f"rig {name} has no method {method}(); a Rig needs reset() -> float and step(u) -> float")
    if not float(rig.dt) > 0:
        raise ValueError(f"rig {name}.dt must be > 0 s, got {rig.dt!r}")
    if not float(rig.u_min) < float(rig.u_max):
        raise ValueError(f"rig {name}: u_min must be < u_max, got u_min={rig.u_min!r}, u_max={rig.u_max!r}")
    if not float(rig.phi_min) < float(rig.phi_max):
        raise ValueError(f"rig {name}: phi_min must be < phi_max, got phi_min={rig.phi_min!r}, phi_max={rig.phi_max!r}")


@dataclass(frozen=True)
class RigLimits:
    """A rig's sample period and ranges, read once (as floats) and passed down.

    Attributes
    ----------
    dt : float
        Sample period (s).
    u_min, u_max : float
        Input range.
    phi_min, phi_max : float
        Output range.

    Examples
    --------
    >>> class Tank:
    ...     dt, u_min, u_max, phi_min, phi_max = 0.01, -6, 6, -1, 1
    ...     def reset(self): return 0.9
    ...     def step(self, u): return 0.9
    >>> RigLimits.of(Tank()).span
    2.0
    """

    dt: float
    u_min: float
    u_max: float
    phi_min: float
    phi_max: float

    @classmethod
    def of(cls, rig: Any) -> "RigLimits":
        """The limits of ``rig``, checked with :func:`check_rig`."""
        check_rig(rig)
        return cls(float(rig.dt), float(rig.u_min), float(rig.u_max), float(rig.phi_min), float(rig.phi_max))

    @property
    def span(self) -> float:
        """``phi_max - phi_min``."""
        return self.phi_max - self.phi_min


def is_hardware_rig(rig: Any) -> bool:
    """Whether ``rig`` drives a physical plant: its ``hardware`` attribute if it has one, else whether it is the UDP driver."""
    hardware = getattr(rig, "hardware", None)
    return bool(hardware) if hardware is not None else type(rig).__name__ == "UdpRig"
