"""The loop view: a controller's linear part, its poles, the loop gain with a learned model, Bode and margins.

A controller (:class:`~anodec.NeuralODEController` or :class:`~anodec.PID`) in its
sampled form is ``x_{k+1} = A x_k + B [phi_k, ref_k]``, ``z_k = C x_k + D [phi_k, ref_k]``
(plus constants), then ``u_k = out(z_k)``: ``mid + half tanh(z)`` for the neural
controller, the clip for the PID. :func:`linear_part` linearises ``out`` (and a
neural controller's anti-windup term) at an operating point. :func:`controller_poles`
are the eigenvalues of ``A``; a pole with ``|z| > 1`` means the controller alone is
unstable (an integrator has ``|z| = 1``, allowed): :func:`check_stability` warns
with :class:`UnstableControllerWarning` (``anodec.export`` does too).

With a learned :class:`~anodec.NeuralODEModel` as the plant, :func:`loop_gain`
breaks the loop at the plant input: ``L = -K_phi P`` with ``P`` the model
linearised at the equilibrium that holds ``reference`` (held input, zero-order
hold at ``dt``) and ``K_phi`` the controller's transfer from ``phi`` to ``u``.
:func:`margins` and :func:`anodec.plots.plot_bode` use python-control (extra
``anodec[control]``).

Examples
--------
>>> from anodec import PID
>>> controller_poles(PID(kp=2.0, ki=30.0), dt=0.01)
array([1.])
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import UnstableControllerWarning

__all__ = ["UnstableControllerWarning", "LinearPart", "Margins", "linear_part", "controller_poles", "check_stability",
           "plant_linearisation", "loop_gain", "frequency_response", "margins"]

#: poles up to ``1 + STABILITY_TOLERANCE`` in modulus count as stable (an integrator folded by RK4 sits at 1 to rounding)
STABILITY_TOLERANCE = 1e-9


@dataclass(frozen=True)
class LinearPart:
    """A sampled controller linearised at an operating point.

    ``x_{k+1} = A x_k + B [dphi_k, dref_k]``, ``du_k = C x_k + D [dphi_k, dref_k]``
    (deviations from the operating point; ``u`` in command units).

    Attributes
    ----------
    A : numpy.ndarray
        ``(nx, nx)``.
    B : numpy.ndarray
        ``(nx, 2)``, columns ``phi`` and ``reference``.
    C : numpy.ndarray
        ``(nx,)``.
    D : numpy.ndarray
        ``(2,)``.
    dt : float
        Sample period (s).
    output_gain : float
        ``du/dz`` of the output map at the operating point (already in ``C`` and ``D``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    output_gain: float


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop gain (python-control's ``stability_margins``).

    Attributes
    ----------
    gain_margin : float
        Factor by which the loop gain may grow before instability (inf: none).
    phase_margin_deg : float
        Phase margin in degrees (inf: the gain never crosses 1).
    phase_crossover_rad_s, gain_crossover_rad_s : float
        Frequencies (rad/s) where the phase is -180 degrees and where the gain is 1 (NaN: none).
    stable : bool
        Whether the closed loop of the linearisations is stable (all poles inside the unit circle).
    """

    gain_margin: float
    phase_margin_deg: float
    phase_crossover_rad_s: float
    gain_crossover_rad_s: float
    stable: bool


def _control():
    try:
        import control
    except ImportError:
        raise ImportError("the loop view (loop_gain, margins, plot_bode) needs python-control: "
                          "pip install 'anodec[control]'") from None
    return control


def _dt(dt) -> float:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite sample period > 0 (s), got {dt!r}")
    return float(dt)


def _pid_part(pid, dt: float) -> LinearPart:
    # states [I_k, d_{k-1}, phi_{k-1}] of PIDRuntime.step; its first sample (no previous phi) is not linear
    a = dt / (pid.derivative_filter + dt)
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0 - a, a / dt], [0.0, 0.0, 0.0]])
    B = np.array([[-dt, dt], [-a / dt, 0.0], [1.0, 0.0]])
    C = np.array([pid.ki, pid.kd * (1.0 - a), pid.kd * a / dt])
    D = np.array([-pid.kp - pid.kd * a / dt, pid.feedforward + pid.kp])
    if pid.kd == 0.0:  # the PI: the integrator alone
        A, B, C = A[:1, :1], B[:1], C[:1]
    return LinearPart(A, B, C, D, dt, 1.0)


def linear_part(controller: Any, dt: float, *, u: float | None = None) -> LinearPart:
    """The controller's linear part at the operating point where it commands ``u``.

    Parameters
    ----------
    controller : NeuralODEController or PID
    dt : float
        Sample period (s).
    u : float, optional
        The held command at the operating point (default: the middle of ``[u_min, u_max]``,
        where ``tanh`` has slope 1). Must lie strictly inside the range for a neural controller.

    Returns
    -------
    LinearPart

    Raises
    ------
    TypeError
        For another kind of controller.
    ValueError
        A bad ``dt`` or ``u``.
    """
    from .controllers import PID, NeuralControllerRuntime, NeuralODEController

    dt = _dt(dt)
    if isinstance(controller, PID):
        return _pid_part(controller, dt)
    if not isinstance(controller, NeuralODEController):
        raise TypeError(f"linear_part takes a NeuralODEController or a PID, got {type(controller).__name__}")
    rt = NeuralControllerRuntime(controller, dt)
    mid, half = 0.5 * (rt.u_max + rt.u_min), 0.5 * (rt.u_max - rt.u_min)
    s = 0.0 if u is None else (float(u) - mid) / half
    if not -1.0 < s < 1.0:
        raise ValueError(f"u={u!r} must lie strictly inside the controller's range ({rt.u_min}, {rt.u_max})")
    v0 = math.atanh(s)
    gain = half * (1.0 - s * s)
    A, B = rt.M.copy(), rt.N[:, :2].copy()
    C, D = rt.a2.copy(), (np.zeros(2) if rt.d is None else rt.d.copy())
    if rt.anti_windup:  # the held term aw (out(v) - v) enters through N's fourth column, slope aw (out'(v0) - 1)
        c = rt.anti_windup_zone
        slope = rt.anti_windup * (((1.0 if abs(v0) <= c else 0.0) if c > 0 else 1.0 - s * s) - 1.0)
        A = A + slope * np.outer(rt.N[:, 3], C)
        B = B + slope * np.outer(rt.N[:, 3], D)
    return LinearPart(A, B, gain * C, gain * D, dt, gain)


def controller_poles(controller: Any, dt: float) -> np.ndarray:
    """Eigenvalues of the sampled controller's state matrix (its poles in ``z``), largest modulus first.

    The state matrix does not depend on the operating point (a neural controller
    without anti-windup), so this is the controller's own stability.
    """
    part = linear_part(controller, dt)
    poles = np.linalg.eigvals(part.A)
    poles = poles[np.argsort(-np.abs(poles), kind="stable")]
    return np.real_if_close(poles)


def check_stability(controller: Any, dt: float, *, stacklevel: int = 2) -> float:
    """The largest pole modulus of the controller; warns if it exceeds 1.

    Parameters
    ----------
    controller : NeuralODEController or PID
    dt : float
        Sample period (s).
    stacklevel : int
        Passed to :func:`warnings.warn`.

    Returns
    -------
    float
        ``max |z|`` over the poles (1 for an integrator).

    Warns
    -----
    UnstableControllerWarning
        If ``max |z| > 1 + STABILITY_TOLERANCE``.
    """
    radius = float(np.max(np.abs(controller_poles(controller, dt))))
    if radius > 1.0 + STABILITY_TOLERANCE:
        warnings.warn(f"the controller's linear part is unstable on its own at dt={dt:g} s: a pole at |z| = {radius:.4g} "
                      "> 1; its state grows while the loop is open or the output saturated (see anodec.loop)",
                      UnstableControllerWarning, stacklevel=stacklevel)
    return radius


def plant_linearisation(model: Any, dt: float, reference: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A learned model linearised at the equilibrium that holds ``phi = reference``, sampled with a zero-order hold.

    At an equilibrium ``A1 [xi; u] + b1 = 0`` the model's ``tanh`` has slope 1, so
    the linearisation is ``dxi/dt = A xi + a u``, ``phi = A2 xi`` with ``A1 = [A a]``.

    Returns
    -------
    Ad, Bd, Cd : numpy.ndarray
        ``(n, n)``, ``(n, 1)``, ``(1, n)`` of the sampled plant.
    u : float
        The held command at the equilibrium.

    Raises
    ------
    ValueError
        If the model has no (unique) equilibrium at ``reference``.
    """
    from scipy.linalg import expm

    dt = _dt(dt)
    A1 = model.A1.detach().double().numpy()
    b1 = model.b1.detach().double().numpy()
    A2 = model.A2.detach().double().numpy().reshape(1, -1)
    b2 = float(model.b2.detach().double().reshape(-1)[0])
    n = A1.shape[0]
    lhs = np.block([[A1], [A2, np.zeros((1, 1))]])
    rhs = np.concatenate([-b1, [float(reference) - b2]])
    try:
        sol = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        raise ValueError(f"the model has no unique equilibrium at phi={reference!r}") from None
    A, a = A1[:, :n], A1[:, n:]
    aug = expm(np.block([[A, a], [np.zeros((1, n + 1))]]) * dt)
    return aug[:n, :n], aug[:n, n:], A2, float(sol[n])


def loop_gain(controller: Any, model: Any, dt: float, reference: float):
    """The loop gain ``L(z) = -K_phi(z) P(z)`` at the operating point ``phi = reference`` (a ``control.StateSpace``).

    Parameters
    ----------
    controller : NeuralODEController or PID
    model : NeuralODEModel
        The plant (``DesignResult.model``).
    dt : float
        Sample period (s).
    reference : float
        The held angle of the operating point.

    Returns
    -------
    control.StateSpace
        Discrete (``dt``), input the plant's command, output the controller's (negated), one each.

    Raises
    ------
    ImportError
        Without python-control.
    ValueError
        If the operating point's command is outside the controller's range.
    """
    control = _control()
    Ad, Bd, Cd, u_eq = plant_linearisation(model, dt, reference)
    part = linear_part(controller, dt, u=u_eq)  # a PID is linear inside its range: u does not matter
    plant = control.ss(Ad, Bd, Cd, np.zeros((1, 1)), part.dt)
    ctrl = control.ss(part.A, part.B[:, :1], part.C[None, :], part.D[None, :1], part.dt)
    return -control.series(plant, ctrl)


def frequency_response(L, n: int = 800) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(omega, magnitude, phase_deg)`` of a discrete system on a log grid from 0.01 rad/s to just below ``pi / dt``.

    The phase is unwrapped; ``L`` is a python-control system, evaluated at ``z = exp(j omega dt)``.
    """
    _control()
    omega = np.logspace(-2, np.log10(0.999 * np.pi / float(L.dt)), int(n))
    resp = np.asarray(L(np.exp(1j * omega * float(L.dt))), complex).ravel()
    return omega, np.abs(resp), np.degrees(np.unwrap(np.angle(resp)))


def margins(controller: Any, model: Any, dt: float, reference: float) -> Margins:
    """Gain and phase margins of :func:`loop_gain` and closed-loop stability.

    The margins come from python-control's ``stability_margins`` on
    :func:`frequency_response` (a dense grid up to the Nyquist frequency).
    """
    control = _control()
    L = loop_gain(controller, model, dt, reference)
    omega, mag, phase = frequency_response(L)
    gm, pm, _, wpc, wgc, _ = control.stability_margins((mag, phase, omega))
    at_nyquist = complex(L(-1.0))  # z = -1: the phase is 0 or -180 deg there exactly, a crossing the grid cannot see
    if at_nyquist.real < 0 and abs(at_nyquist.imag) <= 1e-9 * abs(at_nyquist) and 1.0 / abs(at_nyquist) < gm:
        gm, wpc = 1.0 / abs(at_nyquist), math.pi / float(L.dt)
    closed: Any = control.feedback(L, 1)
    stable = bool(np.all(np.abs(closed.poles()) < 1.0))
    return Margins(float(gm), float(pm), float(wpc), float(wgc), stable)
