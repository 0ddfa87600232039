"""Controllers: the neural-ODE controller of eq. (controller_ode) and a PID baseline.

A controller used on a rig provides ``runtime(dt)``, which returns a stateful
object with ``reset()`` and ``step(phi, reference) -> u``: given the angle
measured at ``t_k`` and the reference there, it returns the command ``u_k``
held over ``[t_k, t_{k+1})``. Any object with ``reset()`` and ``step()`` can
also be passed to :func:`anodec.evaluate` directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from . import _repr
from ._folding import fold_linear_rk4, fold_linear_rk4_torch
from .models import init_uniform

__all__ = ["NeuralODEController", "NeuralControllerRuntime", "PID", "PIDRuntime", "TuneResult", "fold_linear_rk4",
           "pi_controller"]


class NeuralODEController(nn.Module):
    """Neural-ODE output-feedback controller (paper eq. controller_ode).

    ``dxi/dt = A1 [xi; phi; phi_ref] + b1`` and
    ``u = (u_max - u_min) (0.5 tanh(A2 xi + b2) + 0.5) + u_min``, so ``u`` lies
    in ``[u_min, u_max]`` by construction. With latent size 5: 46 parameters.

    Beyond the paper, ``anti_windup > 0`` adds back-calculation on state 0:
    ``dxi_0/dt += anti_windup (tanh(v) - v)`` with ``v = A2 xi + b2``. The term
    vanishes where the output is linear (``tanh(v) = v`` to first order) and,
    when state 0 is an integrator (:func:`pi_controller`), pulls it back while
    the output saturates, like the clipped PID's anti-windup. It is a fixed
    hyperparameter, not trained. The tanh form leaks: ``tanh(v) - v`` is nonzero
    for every ``v != 0``, so an integrator that must hold a large command settles
    with a steady offset (``benchmarks/steady_offset.py``). With
    ``anti_windup_zone = c > 0`` the term is ``anti_windup (clip(v, -c, c) - v)``
    instead: exactly zero while ``|v| <= c`` (the command within ``tanh(c)`` of
    the half-range), a pull back beyond.

    ``feedthrough=True`` adds direct feedthrough: ``v = A2 xi + D [phi; phi_ref] + b2``
    with a trained ``D`` of shape ``(1, 2)`` (48 parameters at latent size 5),
    so ``u_k`` reacts to the angle measured at ``t_k`` without the one-sample
    delay of the state path (a PID's proportional term).

    ``same_sample=True`` (with the sample period ``dt``) is the authors'
    implementation of the paper's class (chain_control,
    ``cc/examples/neural_ode_controller_compact_example_compat.py``): at each
    sample the state first takes one RK4 step of ``dt`` with the current
    ``[phi_k; phi_ref,k]`` held, and ``u_k`` is read from the state after that
    step. The controller ODE is linear, so that step is ``M xi + N [phi; ref; 1]``
    (:func:`fold_linear_rk4`) and ``u_k`` is the output map of this class with
    ``A2 M``, feedthrough ``A2 N[:, :2]`` and bias ``b2 + A2 N[:, 2]``: the same
    46 parameters, with an implicit feedthrough of about ``dt A2 B``.

    Parameters
    ----------
    latent_size : int
        Dimension of the controller state (5 in the paper).
    u_min, u_max : float
        Output range (bar).
    seed : int
        Seed of the parameter initialisation.
    dtype : torch.dtype
        Floating-point type of the parameters.
    anti_windup : float
        Back-calculation gain on state 0 (1/s); 0 (default) is the paper's class.
    anti_windup_zone : float
        0 (default): the term ``anti_windup (tanh(v) - v)``; ``c > 0``: the
        leak-free ``anti_windup (clip(v, -c, c) - v)``.
    feedthrough : bool
        Direct feedthrough of ``[phi; phi_ref]`` to the output (False: the paper's class).
    same_sample : bool
        Read ``u_k`` from the state after the step that takes ``phi_k`` (the authors'
        code); False: from the state before it (the paper's equation read literally).
    dt : float or None
        The sample period of that step (s); needed with ``same_sample`` only.

    Attributes
    ----------
    structural : dict of str to torch.Tensor
        0/1 masks by parameter name, 0 where training must keep an entry as it is
        (empty: everything trains; :func:`pi_controller` marks its integrator row).
    """

    structural: dict[str, torch.Tensor]

    def __init__(
        self,
        latent_size: int = 5,
        u_min: float = -6.0,
        u_max: float = 6.0,
        *,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        anti_windup: float = 0.0,
        feedthrough: bool = False,
        anti_windup_zone: float = 0.0,
        same_sample: bool = False,
        dt: float | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(feedthrough, (bool, np.bool_)):
            raise ValueError(f"feedthrough must be True or False, got {feedthrough!r}")
        self.feedthrough = bool(feedthrough)
        if not isinstance(same_sample, (bool, np.bool_)):
            raise ValueError(f"same_sample must be True or False, got {same_sample!r}")
        self.same_sample = bool(same_sample)
        if self.same_sample:
            if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or not dt > 0:
                raise ValueError(f"same_sample=True needs the sample period dt > 0 (s), got dt={dt!r}")
            if feedthrough or anti_windup:
                raise ValueError("same_sample=True is the authors' form of the paper's class: it takes neither "
                                 f"feedthrough (got {feedthrough!r}) nor anti_windup (got {anti_windup!r})")
        elif dt is not None:
            raise ValueError(f"dt is the period of the same-sample step; it needs same_sample=True (got dt={dt!r})")
        self.dt = float(dt) if self.same_sample else None  # pyright: ignore[reportArgumentType]
        if isinstance(anti_windup, bool) or not isinstance(anti_windup, (int, float)) \
                or not math.isfinite(anti_windup) or anti_windup < 0:
            raise ValueError(f"anti_windup must be a finite gain >= 0 (1/s), got {anti_windup!r}")
        self.anti_windup = float(anti_windup)
        if isinstance(anti_windup_zone, bool) or not isinstance(anti_windup_zone, (int, float)) \
                or not math.isfinite(anti_windup_zone) or anti_windup_zone < 0:
            raise ValueError(f"anti_windup_zone must be a finite pre-activation >= 0 (0: the tanh form), "
                             f"got {anti_windup_zone!r}")
        self.anti_windup_zone = float(anti_windup_zone)
        if int(latent_size) != latent_size or latent_size < 1:
            raise ValueError(f"latent_size must be a positive integer, got {latent_size!r}")
        if not (math.isfinite(u_min) and math.isfinite(u_max)) or u_min >= u_max:
            raise ValueError(f"u_min must be < u_max (both finite), got u_min={u_min!r}, u_max={u_max!r}")
        self.latent_size = int(latent_size)
        self.u_min, self.u_max = float(u_min), float(u_max)
        gen = torch.Generator().manual_seed(int(seed))
        n = self.latent_size
        self.A1 = init_uniform((n, n + 2), n + 2, gen, dtype)
        self.b1 = init_uniform((n,), n + 2, gen, dtype)
        self.A2 = init_uniform((1, n), n, gen, dtype)
        self.b2 = init_uniform((1,), n, gen, dtype)
        if self.feedthrough:  # after the paper's draws: its parameters do not depend on the option
            self.D = nn.Parameter(torch.zeros(1, 2, dtype=dtype))
        self.structural = {}

    def rhs(self, xi: torch.Tensor, phi: torch.Tensor, reference: torch.Tensor,
            pre: torch.Tensor | None = None) -> torch.Tensor:
        """Time derivative of the controller state, ``(B, Lc)``.

        ``pre`` is the output pre-activation the anti-windup term uses
        (default: that of ``xi``; the sampled loop passes the one held from ``t_k``).
        """
        n = self.latent_size
        d = xi @ self.A1[:, :n].T + phi[:, None] * self.A1[:, n] + reference[:, None] * self.A1[:, n + 1] + self.b1
        if self.anti_windup:
            v = self.preactivation(xi, phi, reference) if pre is None else pre
            d = torch.cat([d[:, :1] + self.anti_windup_term(v)[:, None], d[:, 1:]], dim=1)
        return d

    def anti_windup_term(self, v: torch.Tensor) -> torch.Tensor:
        """The back-calculation term added to ``dxi_0/dt`` for pre-activation ``v`` (zero without anti-windup)."""
        c = self.anti_windup_zone
        sat = torch.clamp(v, -c, c) if c > 0 else torch.tanh(v)
        return self.anti_windup * (sat - v)

    def preactivation(self, xi: torch.Tensor, phi: torch.Tensor | None = None,
                      reference: torch.Tensor | None = None) -> torch.Tensor:
        """``v = A2 xi (+ D [phi; ref]) + b2``, shape ``(B,)``: ``u`` is an affine map of ``tanh(v)``.

        ``phi`` and ``reference`` (``(B,)``, at the same instant) are needed with feedthrough only.
        """
        a2, b2, d = self.output_weights()
        v = xi @ a2[0] + b2[0]
        if d is not None:
            if phi is None or reference is None:
                raise ValueError("a controller with feedthrough (or same_sample) needs phi and reference for its output")
            v = v + d[0, 0] * phi + d[0, 1] * reference
        return v

    def output_weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(A2, b2, D)`` of ``v = A2 xi + D [phi; ref] + b2`` from the state before the step (``D``: None without feedthrough).

        With ``same_sample`` they are functions of all the parameters (see the
        class docstring), differentiable, so the fused kernels train this form
        through their feedthrough path.
        """
        if not self.same_sample:
            return self.A2, self.b2, (self.D if self.feedthrough else None)
        n = self.latent_size
        M, N = fold_linear_rk4_torch(self.A1[:, :n], torch.stack([self.A1[:, n], self.A1[:, n + 1], self.b1], dim=1),
                                     float(self.dt))  # pyright: ignore[reportArgumentType]
        a2n = self.A2 @ N
        return self.A2 @ M, self.b2 + a2n[:, 2], a2n[:, :2]

    def output(self, xi: torch.Tensor, phi: torch.Tensor | None = None,
               reference: torch.Tensor | None = None) -> torch.Tensor:
        """Bounded command ``u``, shape ``(B,)`` (``phi``, ``reference``: see :meth:`preactivation`)."""
        return self.command(self.preactivation(xi, phi, reference))

    def command(self, v: torch.Tensor) -> torch.Tensor:
        """The bounded command ``u`` for a pre-activation ``v`` (:meth:`preactivation`)."""
        u_bar = torch.tanh(v)
        u = (self.u_max - self.u_min) * (0.5 * u_bar + 0.5) + self.u_min
        # The clamp is the identity in exact arithmetic; it removes 1-ulp rounding past the bounds.
        return torch.clamp(u, self.u_min, self.u_max)

    def runtime(self, dt: float) -> "NeuralControllerRuntime":
        """The sampled controller for a rig running at period ``dt``."""
        return NeuralControllerRuntime(self, dt)

    def hyperparameters(self) -> dict:
        """Constructor arguments, for the checkpoint sidecar."""
        hp = {
            "latent_size": self.latent_size,
            "u_min": self.u_min,
            "u_max": self.u_max,
            "dtype": str(self.A1.dtype).removeprefix("torch."),
        }
        if self.anti_windup:  # absent for the paper's class: its sidecars stay as they were
            hp["anti_windup"] = self.anti_windup
        if self.anti_windup_zone:
            hp["anti_windup_zone"] = self.anti_windup_zone
        if self.feedthrough:
            hp["feedthrough"] = True
        if self.same_sample:
            hp["same_sample"] = True
            hp["dt"] = self.dt
        return hp

    def extra_repr(self) -> str:
        """``latent_size=5, u=[-6, 6], parameters=46`` (+ the options beyond the paper's class) inside ``NeuralODEController(...)``."""
        hp = self.hyperparameters()
        extra = "".join(f", {k}={hp[k]}" for k in ("anti_windup", "anti_windup_zone", "feedthrough", "same_sample", "dt")
                    if k in hp)
        return (f"latent_size={self.latent_size}, u=[{_repr.num(self.u_min)}, {_repr.num(self.u_max)}]{extra}, "
                f"parameters={sum(p.numel() for p in self.parameters())}")


def pi_controller(
    kp: float,
    ki: float,
    u_min: float,
    u_max: float,
    *,
    latent_size: int = 5,
    tau: float = 0.005,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    anti_windup: bool = False,
    tracking_time: float | None = None,
    feedthrough: bool = False,
    anti_windup_zone: float = 0.0,
) -> NeuralODEController:
    """A :class:`NeuralODEController` that starts as a PI controller with an integrator state.

    The controller class of eq. (controller_ode) is linear in its state, so it
    can hold a PI exactly up to its tanh output bound: state 0 integrates the
    tracking error (``dxi_0/dt = ref - phi``, the row is marked structural in
    ``controller.structural`` so that training keeps it an integrator: integral
    action), state 1 is the error low-passed with time constant ``tau`` (the
    proportional path), and ``u = mid + half tanh((ki xi_0 + kp xi_1) / half)``
    with ``mid, half`` the centre and half-width of ``[u_min, u_max]``. The
    remaining ``latent_size - 2`` states start as stable filters of ``phi`` and
    ``ref`` (pole at -1/s) with zero output weight, so the initial controller
    is the PI and training can add dynamics (lead, feedforward) on top.

    Parameters
    ----------
    kp, ki : float
        PI gains (command units per rad, per rad s).
    u_min, u_max : float
        Output range.
    latent_size : int
        At least 2 (5: the paper's size, 46 parameters).
    tau : float
        Time constant of the proportional path's low-pass (s); keep it above
        ``dt / 2.78`` (the RK4 stability limit of the sampled runtime).
    seed : int
        Seed of the extra states' input weights.
    dtype : torch.dtype
        Floating-point type.
    anti_windup : bool
        Back-calculation anti-windup on the integrator (see
        :class:`NeuralODEController`): ``dxi_0/dt = e + (u - u_lin) / (ki T_t)``
        with ``u_lin`` the unsaturated command, i.e. gain ``half / (ki T_t)``.
    tracking_time : float or None
        ``T_t`` (s); default ``kp / ki`` (the integral time), or 0.1 s if ``kp`` is 0.
    anti_windup_zone : float
        The anti-windup term's form (:class:`NeuralODEController`): 0, ``tanh(v) - v``
        (it leaks a steady offset where the held command is large); ``c > 0``,
        ``clip(v, -c, c) - v`` (none while ``|v| <= c``).
    feedthrough : bool
        The proportional path as direct feedthrough, ``D = kp / half [-1, 1]``
        (no low-pass, no sample of delay); state 1 then starts as the same
        low-pass with zero output weight.

    Returns
    -------
    NeuralODEController
        Its ``structural`` masks mark the integrator row (``A1[0]``, ``b1[0]``) as fixed.

    Examples
    --------
    >>> c = pi_controller(2.0, 30.0, -6.0, 6.0)
    >>> rt = c.runtime(0.01); rt.reset()
    >>> round(rt.step(0.0, 0.1), 6)  # u_0 from the zero state: the centre of the range
    0.0
    """
    if int(latent_size) != latent_size or latent_size < 2:
        raise ValueError(f"latent_size must be an integer >= 2 for a PI start, got {latent_size!r}")
    for name, value in (("kp", kp), ("ki", ki), ("tau", tau)):
        if not math.isfinite(value) or value < 0 or (name == "tau" and value == 0):
            raise ValueError(f"{name} must be finite and >= 0 (tau > 0), got {value!r}")
    n = int(latent_size)
    half = 0.5 * (float(u_max) - float(u_min))
    aw = 0.0
    if anti_windup and ki > 0:
        tt = (kp / ki if kp > 0 else 0.1) if tracking_time is None else float(tracking_time)
        if not math.isfinite(tt) or tt <= 0:
            raise ValueError(f"tracking_time must be a finite time > 0 (s), got {tracking_time!r}")
        aw = half / (ki * tt)
    c = NeuralODEController(latent_size, u_min, u_max, seed=seed, dtype=dtype, anti_windup=aw,
                            feedthrough=feedthrough, anti_windup_zone=anti_windup_zone if aw else 0.0)
    gen = torch.Generator().manual_seed(int(seed) + 7)
    A1 = torch.zeros(n, n + 2, dtype=torch.float64)
    A1[0, n], A1[0, n + 1] = -1.0, 1.0  # integrator of e = ref - phi
    A1[1, 1], A1[1, n], A1[1, n + 1] = -1.0 / tau, -1.0 / tau, 1.0 / tau  # low-passed error
    for j in range(2, n):
        A1[j, j] = -1.0
        A1[j, n:] = torch.rand(2, generator=gen, dtype=torch.float64) * 2 - 1
    A2 = torch.zeros(1, n, dtype=torch.float64)
    A2[0, 0], A2[0, 1] = ki / half, (0.0 if feedthrough else kp / half)
    with torch.no_grad():
        c.A1.copy_(A1.to(dtype))
        c.b1.zero_()
        c.A2.copy_(A2.to(dtype))
        c.b2.zero_()
        if feedthrough:
            c.D.copy_(torch.tensor([[-kp / half, kp / half]], dtype=dtype))
    mask_a1 = torch.ones(n, n + 2, dtype=dtype)
    mask_a1[0] = 0.0
    mask_b1 = torch.ones(n, dtype=dtype)
    mask_b1[0] = 0.0
    c.structural = {"A1": mask_a1, "b1": mask_b1}
    return c


class NeuralControllerRuntime:
    """The neural-ODE controller in its deployed, sampled form (NumPy, float64).

    At ``t_k`` it returns ``u_k`` computed from ``xi(t_k)``, then advances ``xi``
    by one RK4 step with ``phi_k`` and ``phi_ref,k`` held. The step is folded
    into ``xi <- M xi + N [phi, ref, 1]`` (see :func:`fold_linear_rk4`); with
    anti-windup, ``N`` has a fourth column for the held term
    ``anti_windup (tanh(v_k) - v_k)`` (``anti_windup (clip(v_k, -c, c) - v_k)``
    with ``anti_windup_zone = c > 0``). With ``same_sample``, ``u_k`` comes from
    ``xi(t_{k+1}) = M xi_k + N w_k``, folded into the output map (a feedthrough).

    Parameters
    ----------
    controller : NeuralODEController
        The trained controller (its parameters are copied).
    dt : float
        Sample period (s).
    """

    def __init__(self, controller: NeuralODEController, dt: float) -> None:
        n = controller.latent_size
        if controller.same_sample and not math.isclose(float(dt), float(controller.dt), rel_tol=1e-12):  # pyright: ignore[reportArgumentType]
            raise ValueError(f"this controller reads u_k after a step of dt={controller.dt} s (same_sample); "
                             f"it cannot run at period {dt!r} s")
        A1 = controller.A1.detach().double().numpy()
        b1 = controller.b1.detach().double().numpy()
        self.anti_windup = controller.anti_windup
        self.anti_windup_zone = controller.anti_windup_zone
        cols = [A1[:, n], A1[:, n + 1], b1]
        if self.anti_windup:  # a fourth held input: aw (tanh(v_k) - v_k) into state 0
            cols.append(np.eye(n)[0])
        self.M, self.N = fold_linear_rk4(A1[:, :n], np.column_stack(cols), float(dt))
        self.a2 = controller.A2.detach().double().numpy()[0].copy()
        self.b2 = float(controller.b2.detach()[0])
        self.d = controller.D.detach().double().numpy()[0].copy() if controller.feedthrough else None
        if controller.same_sample:  # u_k from M xi_k + N w_k: the output map folded onto the state before the step
            a2 = self.a2
            self.a2, self.d, self.b2 = a2 @ self.M, a2 @ self.N[:, :2], self.b2 + float(a2 @ self.N[:, 2])
        self.u_min, self.u_max = controller.u_min, controller.u_max
        self.xi = np.zeros(n)
        self._w = np.ones(len(cols))

    def reset(self) -> None:
        """Zero the controller state (start of a trial)."""
        self.xi[:] = 0.0

    def step(self, phi: float, reference: float) -> float:
        """Return ``u_k`` and advance the state by one period."""
        v = float(self.a2 @ self.xi) + self.b2
        if self.d is not None:
            v += float(self.d[0]) * phi + float(self.d[1]) * reference
        u_bar = math.tanh(v)
        u = min(max((self.u_max - self.u_min) * (0.5 * u_bar + 0.5) + self.u_min, self.u_min), self.u_max)
        self._w[0] = phi
        self._w[1] = reference
        if self.anti_windup:
            c = self.anti_windup_zone
            self._w[3] = self.anti_windup * ((min(max(v, -c), c) if c > 0 else u_bar) - v)
        self.xi = self.M @ self.xi + self.N @ self._w
        return u


@dataclass
class TuneResult:
    """What :func:`anodec.tune_pid` did (attached to the returned PID as ``pid.tuning``).

    Attributes
    ----------
    rig_time_s : float
        Rig time used (s), after each ``reset()``, relay experiment included.
    trials : int
        Rig trials run (relay experiments and candidate evaluations).
    aborted : int
        Trials stopped because the angle ran into a limit.
    ku, tu : float
        Ultimate gain and period from the relay experiment (NaN if it gave no oscillation).
    rule : str
        ``"tyreus-luyben, then ziegler-nichols"`` (with ``" (relay attempt N)"`` after retries) or
        ``"range-fallback (...)"`` (why); ``"; start lowered to the noise bound"`` when the bounds lowered the origin.
    initial : tuple of float
        ``(kp, ki)`` of the search's lattice origin (Ziegler-Nichols, or the fallback).
    best_cost : float
        Mean training RMSE (deg) of the returned gains.
    history : list of dict
        One entry per evaluated candidate: ``kp, ki, cost, aborted, chatter`` (the largest mean per-sample
        command change of its trials, as a share of the command range).
    relay_attempts : list of dict
        One entry per relay experiment: ``amplitude, centre, duration_s, switches, outcome``
        (``"oscillated"``, or why it was retried or given up).
    noise : float
        Angle-noise estimate (rad) from the relay experiments (NaN without one).
    kp_max, ki_max : float
        The gain bounds the noise gives (``inf`` without a noise estimate).
    beyond_bounds : int
        Candidates of the search not run because they exceed the bounds.
    chattered : int
        Candidates rejected because their command chattered.
    hold_still_cost : float
        RMSE (deg) of holding the start angle on the training references, beside ``best_cost``.
    best_median, hold_still_median : float
        Median absolute error (deg, mean over the training references) of the returned gains and of holding the
        start angle.
    """

    rig_time_s: float = 0.0
    trials: int = 0
    aborted: int = 0
    ku: float = math.nan
    tu: float = math.nan
    rule: str = ""
    initial: tuple[float, float] = (math.nan, math.nan)
    best_cost: float = math.inf
    history: list = field(default_factory=list)
    relay_attempts: list = field(default_factory=list)
    noise: float = math.nan
    kp_max: float = math.inf
    ki_max: float = math.inf
    beyond_bounds: int = 0
    chattered: int = 0
    hold_still_cost: float = math.nan
    best_median: float = math.inf
    hold_still_median: float = math.nan

    def __repr__(self) -> str:
        return (f"TuneResult(rule={self.rule!r}, {self.trials} trials ({self.aborted} aborted), rig time {_repr.num(self.rig_time_s)} s, "
                f"ku={_repr.num(self.ku)}, tu={_repr.num(self.tu)} s, start kp={_repr.num(self.initial[0])}, ki={_repr.num(self.initial[1])}, "
                f"training RMSE {_repr.num(self.best_cost)} deg (hold still {_repr.num(self.hold_still_cost)}), {len(self.history)} candidates)")


@dataclass
class PID:
    """PID baseline with clipped output (the paper's PI: ``kp=2, ki=30, kd=0``).

    ``u_k = clip(ff * r_k + kp e_k + ki I_k + kd d_k, u_min, u_max)`` with
    ``e = r - phi``. Anti-windup by conditional integration: the integral is
    not advanced while the output is saturated and the error would drive it
    further into saturation (the paper only says the output is clipped).
    The derivative acts on the measurement (no kick on reference steps)
    through a first-order filter with time constant ``derivative_filter``.

    Parameters
    ----------
    kp : float
        Proportional gain (bar/rad).
    ki : float
        Integral gain (bar/(rad s)).
    kd : float
        Derivative gain (bar s/rad).
    u_min, u_max : float
        Output range (bar).
    feedforward : float
        Static reference feedforward gain (bar/rad); 0 for the paper's PI.
    derivative_filter : float
        Time constant of the derivative filter (s).
    anti_windup : bool
        Conditional integration on (default) or plain clipping only.
    tuning : TuneResult or None
        What :func:`anodec.tune_pid` did, on the PIDs it returns; None otherwise
        (left out of ``repr`` and ``==``).
    """

    kp: float = 2.0
    ki: float = 30.0
    kd: float = 0.0
    u_min: float = -6.0
    u_max: float = 6.0
    feedforward: float = 0.0
    derivative_filter: float = 0.02
    anti_windup: bool = True
    tuning: TuneResult | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max)) or self.u_min >= self.u_max:
            raise ValueError(f"u_min must be < u_max (both finite), got u_min={self.u_min!r}, u_max={self.u_max!r}")
        for name in ("kp", "ki", "kd", "feedforward", "derivative_filter"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"PID.{name} must be finite, got {value!r}")
        if self.derivative_filter < 0:
            raise ValueError(f"PID.derivative_filter must be >= 0 s, got {self.derivative_filter!r}")

    def __repr__(self) -> str:
        # plain floats (a tuner's gains are numpy floats); the defaults of the options left out; eval() gives the PID back
        defaults = {"feedforward": 0.0, "derivative_filter": 0.02, "anti_windup": True}
        fields = {"kp": self.kp, "ki": self.ki, "kd": self.kd, "u_min": self.u_min, "u_max": self.u_max,
                  **{k: getattr(self, k) for k, v in defaults.items() if getattr(self, k) != v}}
        return "PID(" + ", ".join(f"{k}={v!r}" if isinstance(v, bool) else f"{k}={float(v)!r}" for k, v in fields.items()) + ")"

    def runtime(self, dt: float) -> "PIDRuntime":
        """The stateful sampled PID for period ``dt``."""
        return PIDRuntime(self, dt)


@dataclass
class PIDRuntime:
    """Stateful sampled form of :class:`PID` (see there)."""

    pid: PID
    dt: float
    integral: float = 0.0
    derivative: float = 0.0
    _last_phi: float | None = field(default=None, repr=False)

    def reset(self) -> None:
        """Zero the integral and derivative states."""
        self.integral = 0.0
        self.derivative = 0.0
        self._last_phi = None

    def step(self, phi: float, reference: float, offset: float = 0.0) -> float:
        """Return ``u_k`` for the angle and reference at ``t_k``.

        ``offset`` is added to the command before the clip (and so counts for the anti-windup): the reference
        feedforward of :class:`~anodec.feedforward.FeedforwardPI` and :class:`~anodec.feedforward.PreviewPI`.
        """
        p = self.pid
        error = reference - phi
        if p.kd != 0.0 and self._last_phi is not None:
            raw = -(phi - self._last_phi) / self.dt
            alpha = self.dt / (p.derivative_filter + self.dt)
            self.derivative += alpha * (raw - self.derivative)
        self._last_phi = phi
        unclipped = offset + p.feedforward * reference + p.kp * error + p.ki * self.integral + p.kd * self.derivative
        u = min(max(unclipped, p.u_min), p.u_max)
        saturated_up = unclipped > p.u_max and error > 0
        saturated_down = unclipped < p.u_min and error < 0
        if not (p.anti_windup and (saturated_up or saturated_down)):
            self.integral += error * self.dt
        return u
