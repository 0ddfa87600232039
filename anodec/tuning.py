"""A PI auto-tuner for any :class:`~anodec.rig.Rig`: relay experiment, tuning rule, budgeted refinement.

:func:`tune_pid` is what a user would do by hand on a new plant, automated and
with a rig-time budget:

1. **Relay feedback** (Åström & Hägglund 1984) around the middle of the
   angle range: ``u = u_bias +- d`` switched on the sign of the error (with a
   small hysteresis), the bias adapted each period so that both half-periods
   last equally long. The steady oscillation gives the ultimate gain
   ``K_u = 4 d / (pi a)`` and period ``T_u``. The experiment stops after
   three periods, or when the angle runs into a limit (then it is repeated
   up to four more times, each with half the relay amplitude).
2. **Tuning rules**: the first closed-loop trial runs the conservative
   Tyreus-Luyben gains (``k_p = K_u / 3.2``, ``T_i = 2.2 T_u``), the second
   Ziegler-Nichols (``k_p = 0.45 K_u``, ``T_i = T_u / 1.2``); the search
   starts from the better. Without a usable oscillation it falls back to gains
   scaled by the ranges (``k_p = 0.2 (u range)/(phi range)``, ``T_i = 0.5 s``).
3. **Refinement**: a coarse-to-fine compass search over ``(log k_p, log k_i)``
   (first step a factor 2, halved in log when no move helps), each candidate scored by its
   tracking RMSE on training references the tuner draws itself from
   ``seed`` (steps and a spline in the central 60 % of the angle range).
   The moves tried are both gains up, ``k_i`` up, ``k_p`` up, then down;
   a move that helps is repeated while it keeps helping. Trials that enter the outer 2 % of the angle range after leaving it are
   stopped there (and counted); a stopped trial scores ``1000 (2 - f)``
   degrees, ``f`` the fraction of the trial completed, so on an
   open-loop-unstable plant, where the relay rule's gains may still be too low,
   the search moves towards the gains that keep the plant away from its limits
   longest until it finds stabilising ones.

Every trial starts from ``rig.reset()``. The rig time counted is the time
after each ``reset()`` (the plant's own preconditioning is not counted, as in
:func:`anodec.design`). The output is clipped and the integrator uses
conditional integration (:class:`anodec.controllers.PID`).
"""

from __future__ import annotations

import math

import numpy as np

from .controllers import PID, TuneResult  # TuneResult lives beside the PID that carries it (pid.tuning)
from .protocols import check_rig
from .signals import spline_reference, time_grid

__all__ = ["TuneResult", "tune_pid", "pi_trial_cost"]

#: tag mixed into the tuner's seed so its draws never coincide with other seeded draws
_TUNE_TAG = 0x7475_6E65  # "tune"
#: fraction of the angle range at each end where a tuning trial is stopped
LIMIT_MARGIN = 0.02
#: fraction of the angle range (centred) the tuner's training references span
REFERENCE_FRACTION = 0.6
#: score (deg) of a stopped trial, times (2 - fraction completed)
ABORT_COST = 1000.0


class _Budget:
    def __init__(self, rig, budget_s: float, result: TuneResult) -> None:
        self.rig, self.budget_s, self.result = rig, float(budget_s), result
        self.dt = float(rig.dt)
        lo, hi = float(rig.phi_min), float(rig.phi_max)
        m = LIMIT_MARGIN * (hi - lo)
        self.safe_lo, self.safe_hi = lo + m, hi - m

    @property
    def left_s(self) -> float:
        return self.budget_s - self.result.rig_time_s

    def run(self, policy, n: int):
        """Run one trial of at most ``n`` samples; ``policy(k, phi) -> u``. Returns (phis, us, aborted)."""
        rig = self.rig
        lo, hi = float(rig.u_min), float(rig.u_max)
        phi = _finite(rig.reset(), rig, 0)
        phis, us = np.empty(n), np.empty(n)
        left_band = not (phi < self.safe_lo or phi > self.safe_hi)
        aborted = False
        k = 0
        for k in range(n):
            inside = self.safe_lo <= phi <= self.safe_hi
            if inside:
                left_band = True
            elif left_band:
                aborted = True
                break
            phis[k] = phi
            u = min(max(float(policy(k, phi)), lo), hi)
            us[k] = u
            if k < n - 1:
                phi = _finite(rig.step(u), rig, k + 1)
        else:
            k = n
        self.result.trials += 1
        self.result.rig_time_s += k * self.dt
        if aborted:
            self.result.aborted += 1
        return phis[:k], us[:k], aborted


def _finite(value, rig, k: int) -> float:
    phi = float(value)
    if not math.isfinite(phi):
        raise RuntimeError(f"rig {type(rig).__name__} returned {phi!r} at sample {k} while tuning; expected a finite angle")
    return phi


def _relay(b: _Budget, r0: float, amplitude: float, duration_s: float) -> tuple[float, float, bool]:
    """One relay experiment; returns (ku, tu, aborted). NaN when no steady oscillation was seen."""
    rig = b.rig
    u_lo, u_hi = float(rig.u_min), float(rig.u_max)
    centre = 0.5 * (u_lo + u_hi)
    eps = 0.01 * (float(rig.phi_max) - float(rig.phi_min))
    state = {"bias": centre, "d": amplitude, "sign": 1.0, "last_switch": 0, "switches": [], "phase_len": []}
    n = int(round(duration_s / b.dt))

    def policy(k: int, phi: float) -> float:
        e = r0 - phi
        s = state["sign"]
        if s > 0 and e < -eps or s < 0 and e > eps:
            length = k - state["last_switch"]
            state["phase_len"].append((s, length))
            state["switches"].append(k)
            state["last_switch"] = k
            state["sign"] = -s
            pl = state["phase_len"]
            if len(pl) >= 2 and len(pl) % 2 == 0:
                pos = sum(L for sg, L in pl[-2:] if sg > 0)
                neg = sum(L for sg, L in pl[-2:] if sg < 0)
                if pos + neg > 0:
                    bias = state["bias"] + state["d"] * 0.5 * (pos - neg) / (pos + neg)
                    state["bias"] = min(max(bias, u_lo + state["d"]), u_hi - state["d"])
        return state["bias"] + state["sign"] * state["d"]

    phis, _, aborted = b.run(policy, n)
    sw = state["switches"]
    if aborted or len(sw) < 5:
        return math.nan, math.nan, aborted
    # last two full periods (4 switches)
    start, end = sw[-5], sw[-1]
    seg = phis[start:end]
    a = 0.5 * (seg.max() - seg.min())
    tu = (end - start) * b.dt / 2.0
    if not (a > 0 and tu > 0):
        return math.nan, math.nan, False
    return 4.0 * state["d"] / (math.pi * a), tu, False


def _training_references(rig, seed: int, n: int, count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _TUNE_TAG]))
    lo, hi = float(rig.phi_min), float(rig.phi_max)
    mid, half = 0.5 * (lo + hi), 0.5 * REFERENCE_FRACTION * (hi - lo)
    a, bnd = mid - half, mid + half
    t = time_grid(n * float(rig.dt), float(rig.dt))
    refs = []
    for i in range(count):
        if i % 2 == 0:
            # steps: a level for the first part, a second level later, then a third
            levels = rng.uniform(a, bnd, size=3)
            cuts = np.sort(rng.uniform(0.25, 0.85, size=2)) * n
            ref = np.full(n, levels[0])
            ref[int(cuts[0]):] = levels[1]
            ref[int(cuts[1]):] = levels[2]
        else:
            times, values = [0.0], [rng.uniform(a, bnd)]
            while times[-1] < t[-1]:
                times.append(times[-1] + rng.uniform(0.5, 1.5))
                values.append(rng.uniform(a, bnd))
            ref = np.clip(spline_reference(t, times, values), a, bnd)
        refs.append(ref)
    return refs


def pi_trial_cost(rig, pid: PID, reference: np.ndarray, *, abort_at_limits: bool = False) -> tuple[float, bool]:
    """RMSE (deg) of ``pid`` tracking ``reference`` on ``rig`` from ``reset()``.

    Parameters
    ----------
    rig : Rig
    pid : PID
    reference : numpy.ndarray
        Reference angles (rad) at ``rig.dt``.
    abort_at_limits : bool
        Stop (and return ``inf``) when the angle enters the outer 2 % of the range after leaving it.

    Returns
    -------
    rmse_deg : float
    aborted : bool
    """
    b = _Budget(rig, math.inf, TuneResult())
    if not abort_at_limits:
        b.safe_lo, b.safe_hi = -math.inf, math.inf
    rt = pid.runtime(float(rig.dt))
    rt.reset()
    ref = np.asarray(reference, float)
    phis, _, aborted = b.run(lambda k, phi: rt.step(phi, float(ref[k])), ref.size)
    if aborted:
        return math.inf, True
    return float(np.degrees(np.sqrt(np.mean((phis - ref) ** 2)))), False


def tune_pid(
    rig,
    *,
    seed: int = 0,
    budget_s: float = 60.0,
    trial_s: float = 3.0,
    n_references: int | None = None,
    relay_s: float | None = None,
    first_step: float = 2.0,
) -> PID:
    """Tune a PI controller on ``rig`` within ``budget_s`` seconds of rig time.

    Parameters
    ----------
    rig : Rig
        The plant (any object satisfying :class:`anodec.rig.Rig`).
    seed : int
        Seed of the tuner's training references.
    budget_s : float
        Rig time (s) the tuner may use, counted after each ``reset()``;
        at least ``2 * trial_s``.
    trial_s : float
        Length of each candidate-evaluation trial (s).
    n_references : int, optional
        Training references each candidate is scored on (default: 1 below
        120 s of budget, else 2).
    relay_s : float, optional
        Length of the relay experiment (default ``min(8, 0.25 budget_s)``).
    first_step : float
        Initial multiplicative step of the search (halved in log down to 2^(1/4)).

    Returns
    -------
    PID
        ``kd = 0``, output range the rig's, conditional-integration anti-windup.
        ``pid.tuning`` is the :class:`TuneResult` (rig time, trials, aborts, history).

    Raises
    ------
    ValueError
        If the budget cannot hold one relay experiment and two candidate trials.
    RuntimeError
        If the rig returns a non-finite angle.
    """
    check_rig(rig)
    if not (math.isfinite(budget_s) and math.isfinite(trial_s)) or trial_s <= 0 or budget_s < 2 * trial_s:
        raise ValueError(f"budget_s must be finite and >= 2 * trial_s = {2 * trial_s!r} s, got budget_s={budget_s!r}")
    result = TuneResult()
    b = _Budget(rig, budget_s, result)
    dt = float(rig.dt)
    u_lo, u_hi = float(rig.u_min), float(rig.u_max)
    p_lo, p_hi = float(rig.phi_min), float(rig.phi_max)
    n_refs = n_references if n_references is not None else (1 if budget_s < 120 else 2)
    n_trial = max(2, int(round(trial_s / dt)))

    # 1. relay experiment (repeated once at half amplitude if it runs into a limit)
    relay_s = min(8.0, 0.25 * budget_s) if relay_s is None else float(relay_s)
    r0 = 0.5 * (p_lo + p_hi)
    amplitude = 0.5 * 0.5 * (u_hi - u_lo)
    ku = tu = math.nan
    if not (math.isfinite(first_step) and first_step > 1):
        raise ValueError(f"first_step must be a finite factor > 1, got {first_step!r}")
    for _ in range(5):
        if b.left_s < relay_s + n_refs * trial_s:
            break
        ku, tu, aborted = _relay(b, r0, amplitude, relay_s)
        if not aborted:
            break
        amplitude *= 0.5
    result.ku, result.tu = ku, tu
    if math.isfinite(ku) and math.isfinite(tu):
        # lattice origin: Ziegler-Nichols; the first trial runs Tyreus-Luyben (conservative)
        kp0, ti0 = 0.45 * ku, tu / 1.2
        result.rule = "tyreus-luyben, then ziegler-nichols"
    else:
        kp0, ti0 = 0.2 * (u_hi - u_lo) / (p_hi - p_lo), 0.5
        result.rule = "range-fallback"
    ki0 = kp0 / ti0
    result.initial = (kp0, ki0)

    # 2. compass search on the tuner's own training references
    refs = _training_references(rig, seed, n_trial, n_refs)
    cache: dict[tuple[int, int], float] = {}

    def cost(ix: int, iy: int, step_log: float) -> float | None:
        key = (ix, iy)
        if key in cache:
            return cache[key]
        if b.left_s < n_refs * trial_s - 1e-9:
            return None
        kp, ki = kp0 * math.exp(ix * step_log), ki0 * math.exp(iy * step_log)
        pid = PID(kp=kp, ki=ki, kd=0.0, u_min=u_lo, u_max=u_hi)
        total, aborted = 0.0, False
        for ref in refs:
            rt = pid.runtime(dt)
            rt.reset()
            phis, _, ab = b.run(lambda k, phi, rt=rt, ref=ref: rt.step(phi, float(ref[k])), ref.size)
            if ab:
                aborted = True
                c = ABORT_COST * (2.0 - phis.size / ref.size)
                break
            total += float(np.mean((phis - ref) ** 2))
        if not aborted:
            c = float(np.degrees(np.sqrt(total / len(refs))))
        cache[key] = c
        result.history.append({"kp": kp, "ki": ki, "cost": c if not aborted else math.inf, "aborted": aborted})
        return c

    # Work on an integer lattice of the finest step so cached points are reused across scales.
    fine = math.log(2.0) / 4.0
    scale = max(1, int(round(math.log(first_step) / fine)))  # current step in lattice units
    best, cx, cy = math.inf, 0, 0
    starts = [(0, 0)]
    if result.rule.startswith("tyreus"):
        # Tyreus-Luyben (kp = Ku/3.2, Ti = 2.2 Tu) on the lattice: kp x0.69, ki x0.26 of Ziegler-Nichols
        starts = [(round(math.log((1 / 3.2) / 0.45) / fine), round(math.log((1 / 3.2 / 2.2) / (0.45 * 1.2)) / fine)), (0, 0)]
    for sx, sy in starts:
        c = cost(sx, sy, fine)
        if c is not None and c < best:
            best, cx, cy = c, sx, sy
    while scale >= 1 and b.left_s >= n_refs * trial_s - 1e-9:
        moved = False
        for dx, dy in ((scale, scale), (0, scale), (scale, 0), (-scale, 0), (0, -scale), (-scale, -scale)):
            c = cost(cx + dx, cy + dy, fine)
            if c is None:
                break
            if c < best:
                best, cx, cy, moved = c, cx + dx, cy + dy, True
                # keep going in the same direction while it helps
                while True:
                    c2 = cost(cx + dx, cy + dy, fine)
                    if c2 is None or not c2 < best:
                        break
                    best, cx, cy = c2, cx + dx, cy + dy
                break
        if not moved:
            scale = scale // 2 if scale > 1 else 0
    kp, ki = kp0 * math.exp(cx * fine), ki0 * math.exp(cy * fine)
    result.best_cost = best if best < ABORT_COST else math.inf
    pid = PID(kp=kp, ki=ki, kd=0.0, u_min=u_lo, u_max=u_hi)
    pid.tuning = result
    return pid
