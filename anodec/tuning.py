"""A PI auto-tuner for any :class:`~anodec.rig.Rig`: relay experiment, tuning rule, budgeted refinement.

:func:`tune_pid` is what a user would do by hand on a new plant, automated and
with a rig-time budget:

1. **Relay feedback** (Åström & Hägglund 1984) around the middle of the
   angle range: ``u = u_bias +- d`` switched on the sign of the error (with a
   small hysteresis), the bias adapted each period so that both half-periods
   last equally long. The steady oscillation gives the ultimate gain
   ``K_u = 4 d / (pi a)`` and period ``T_u``. The experiment stops after
   three periods, or when the angle runs into a limit. An experiment that
   gives no oscillation is repeated (another amplitude, centre or length; see
   :func:`tune_pid`), up to five attempts in all.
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

The search runs no gains beyond the bounds the angle noise sets, rejects
candidates whose command chatters, and the result is checked against holding
the start angle (:func:`tune_pid`).

Every trial starts from ``rig.reset()``. The rig time counted is the time
after each ``reset()`` (the plant's own preconditioning is not counted, as in
:func:`anodec.design`). The output is clipped and the integrator uses
conditional integration (:class:`anodec.controllers.PID`).
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np

from .controllers import PID, TuneResult  # TuneResult lives beside the PID that carries it (pid.tuning)
from .errors import PoorTuningError, TuningWarning
from .protocols import check_rig
from .signals import spline_reference, time_grid

__all__ = ["TuneResult", "tune_pid", "pi_trial_cost", "TuningWarning", "PoorTuningError"]

#: tag mixed into the tuner's seed so its draws never coincide with other seeded draws
_TUNE_TAG = 0x7475_6E65  # "tune"
#: fraction of the angle range at each end where a tuning trial is stopped
LIMIT_MARGIN = 0.02
#: fraction of the angle range (centred) the tuner's training references span
REFERENCE_FRACTION = 0.6
#: score (deg) of a stopped trial, times (2 - fraction completed)
ABORT_COST = 1000.0
#: relay experiments tried at most before the range rule
RELAY_ATTEMPTS = 5
#: largest share of the command range the angle noise may move the command by, through kp or through ki in one sample
NOISE_FRACTION = 0.1
#: a candidate whose command moves more than this share of the command range per sample, on average, chatters
CHATTER_LIMIT = 0.25
#: the tuned gains must score below this fraction of holding the start angle, or the tuning is reported as failed
HOLD_MARGIN = 0.9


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


class _RelayOutcome(NamedTuple):
    ku: float
    tu: float
    aborted: bool
    switches: int
    sign: float  # the relay's push at the end (+1: u above its bias), i.e. towards r0
    returning: bool  # since the last switch the angle has come back towards r0 by more than the hysteresis
    phis: np.ndarray


def _relay(b: _Budget, r0: float, amplitude: float, duration_s: float, centre: float) -> _RelayOutcome:
    """One relay experiment around ``centre``; ku, tu are NaN when no steady oscillation was seen."""
    rig = b.rig
    u_lo, u_hi = float(rig.u_min), float(rig.u_max)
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
    since = np.abs(r0 - phis[sw[-1]:]) if sw and sw[-1] < phis.size else np.zeros(1)
    out = _RelayOutcome(math.nan, math.nan, aborted, len(sw), state["sign"], bool(since.max() - since[-1] > eps), phis)
    if aborted or len(sw) < 5:
        return out
    # last two full periods (4 switches)
    start, end = sw[-5], sw[-1]
    seg = phis[start:end]
    a = 0.5 * (seg.max() - seg.min())
    tu = (end - start) * b.dt / 2.0
    if not (a > 0 and tu > 0):
        return out
    return out._replace(ku=4.0 * state["d"] / (math.pi * a), tu=tu)


def _noise(trials: list[np.ndarray]) -> float:
    """Angle-noise estimate (rad): the MAD of the second differences of ``trials``, scaled to a white-noise std.

    A second difference of white noise of std ``s`` has std ``sqrt(6) s``; the median absolute deviation
    (``/ 0.6745``) ignores the relay's switches. What the plant's own motion adds makes the estimate high,
    the bound it gives conservative. NaN without samples.
    """
    d2 = np.concatenate([np.diff(p, 2) for p in trials if p.size > 2] or [np.empty(0)])
    if d2.size == 0:
        return math.nan
    return float(np.median(np.abs(d2 - np.median(d2))) / 0.6745 / math.sqrt(6.0))


def _next_relay(out: _RelayOutcome, amplitude: float, centre: float, duration_s: float, u_lo: float, u_hi: float):
    """What a failed relay attempt shows, and the next attempt: ``(outcome, (amplitude, centre, duration_s) or None)``."""
    if out.aborted and out.switches >= 2:
        # it oscillated, but into a limit: half the amplitude (the one retry the tuner had before)
        return f"limit after {out.switches} switches (overshoot)", (0.5 * amplitude, centre, duration_s)
    if not out.aborted and out.switches >= 5:
        return f"{out.switches} switches without amplitude", None
    if out.aborted:
        what = "limit (drift against the relay)"
    elif out.switches == 0:
        what = "no switch (never reached the set point)"
    elif not out.returning:
        what = f"drift against the relay after {out.switches} switches"  # it crossed r0 and stays away
    else:
        # it switched, fewer than 5 times, and is coming back: too slow for the experiment, give it twice the time
        return f"{out.switches} switches in {duration_s:g} s (too slow)", (amplitude, centre, 2.0 * duration_s)
    # Push harder. A drift asks for another centre (moved one amplitude the way the relay pushed), a set point never
    # reached for a larger amplitude (a deadband); each falls back on the other once it is used up.
    bigger = min(2.0 * amplitude, 0.5 * (u_hi - u_lo))
    moves = [(amplitude, min(max(centre + out.sign * amplitude, u_lo + amplitude), u_hi - amplitude)),
             (bigger, min(max(centre, u_lo + bigger), u_hi - bigger))]
    for d, c in moves if out.aborted or out.switches else moves[::-1]:
        if (d, c) != (amplitude, centre):
            return what, (d, c, duration_s)
    return what + " at the full command range", None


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
    on_poor: str = "warn",
) -> PID:
    """Tune a PI controller on ``rig`` within ``budget_s`` seconds of rig time; fail loudly, never silently.

    The relay experiment, the rules and the search are described in :mod:`anodec.tuning`. Three checks
    make a failure visible instead of returning gains that only look tuned:

    * **Relay retries.** An experiment that runs into a range limit after oscillating (two or more
      switches) is repeated with half the amplitude. One that drifts into a limit against the relay's
      push (fewer than two switches), or that crossed the set point and does not come back (by more
      than the relay's hysteresis since its last switch), is repeated with the relay's centre moved one
      amplitude the way it pushed, then with twice the amplitude; one that never reaches the set point
      (no switch, a deadband) with twice the amplitude (up to the full command range), then with the
      centre moved. One that switches fewer than five times and is coming back is repeated with twice
      the time. At most :data:`RELAY_ATTEMPTS` attempts, each only while the budget keeps room for the
      search; without an oscillation the range rule is used. Every attempt is in
      ``pid.tuning.relay_attempts``, the path in ``pid.tuning.rule``.
    * **Gain bounds.** The angle noise ``sigma`` is estimated from the relay experiments (the median
      absolute deviation of the angle's second differences, ``pid.tuning.noise``). The search runs no
      candidate with ``kp * sigma`` or ``ki * dt * sigma`` above :data:`NOISE_FRACTION` of the command
      range (``pid.tuning.kp_max``, ``ki_max``: the command noise the proportional term, and the integral
      in one sample, add); the search's origin is lowered to them. A candidate whose command moves, on
      average, more than :data:`CHATTER_LIMIT` of the command range from one sample to the next in any
      of its trials is a relay in effect (the valve would chatter): it is rejected (cost ``inf``,
      ``chatter`` in its history entry), its remaining trials not run.
    * **Against holding still.** Every candidate trial starts from ``rig.reset()``. Holding the angle
      measured at that start scores ``sqrt(mean((ref - phi_start)^2))`` on the same training references
      (``pid.tuning.hold_still_cost``, deg, from the returned candidate's own trials; no extra rig time),
      and a median absolute error ``median(|ref - phi_start|)`` (``hold_still_median``). The tuning
      failed if neither the returned gains' training RMSE (``best_cost``) is below :data:`HOLD_MARGIN`
      times the first nor their median absolute error (``best_median``) below that fraction of the
      second. (The RMSE alone can be ruled by a large step no controller follows quickly: on the
      unstable suite plant, seed 0, no PI of a 25 x 25 grid beats holding still by 10 % on the tuner's
      reference, while the tuned PI's median error is half of holding still's.) A failure gives a
      :class:`~anodec.errors.TuningWarning` (``on_poor="warn"``) or a
      :class:`~anodec.errors.PoorTuningError` (``on_poor="raise"``), with the numbers and the gains.
      Recipes that start from the tuner (``recipe="robust"``) inherit the check.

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
    on_poor : {"warn", "raise"}
        What a result not clearly better than holding still does.

    Returns
    -------
    PID
        ``kd = 0``, output range the rig's, conditional-integration anti-windup.
        ``pid.tuning`` is the :class:`TuneResult` (rig time, trials, aborts, relay attempts, bounds,
        the hold-still cost, history).

    Raises
    ------
    ValueError
        If the budget cannot hold one relay experiment and two candidate trials, or an option is invalid.
    RuntimeError
        If the rig returns a non-finite angle.
    PoorTuningError
        With ``on_poor="raise"``, if the result is not clearly better than holding still (a RuntimeError).

    Warns
    -----
    TuningWarning
        With ``on_poor="warn"``, if the result is not clearly better than holding still.

    Examples
    --------
    >>> from anodec.plants import DeadTimeRig
    >>> pid = tune_pid(DeadTimeRig(0), seed=0, budget_s=20.0)
    >>> r = pid.tuning
    >>> r.rule, r.best_cost < HOLD_MARGIN * r.hold_still_cost
    ('tyreus-luyben, then ziegler-nichols', True)
    """
    check_rig(rig)
    if not (math.isfinite(budget_s) and math.isfinite(trial_s)) or trial_s <= 0 or budget_s < 2 * trial_s:
        raise ValueError(f"budget_s must be finite and >= 2 * trial_s = {2 * trial_s!r} s, got budget_s={budget_s!r}")
    if on_poor not in ("warn", "raise"):
        raise ValueError(f"on_poor must be 'warn' or 'raise', got {on_poor!r}")
    result = TuneResult()
    b = _Budget(rig, budget_s, result)
    dt = float(rig.dt)
    u_lo, u_hi = float(rig.u_min), float(rig.u_max)
    p_lo, p_hi = float(rig.phi_min), float(rig.phi_max)
    n_refs = n_references if n_references is not None else (1 if budget_s < 120 else 2)
    n_trial = max(2, int(round(trial_s / dt)))

    # 1. relay experiment, retried (see the docstring) while it gives no oscillation
    relay_s = min(8.0, 0.25 * budget_s) if relay_s is None else float(relay_s)
    r0 = 0.5 * (p_lo + p_hi)
    amplitude, centre, duration = 0.5 * 0.5 * (u_hi - u_lo), 0.5 * (u_lo + u_hi), relay_s
    ku = tu = math.nan
    if not (math.isfinite(first_step) and first_step > 1):
        raise ValueError(f"first_step must be a finite factor > 1, got {first_step!r}")
    relay_phis: list[np.ndarray] = []
    for _ in range(RELAY_ATTEMPTS):
        if b.left_s < duration + n_refs * trial_s:
            break
        out = _relay(b, r0, amplitude, duration, centre)
        relay_phis.append(out.phis)
        attempt = {"amplitude": amplitude, "centre": centre, "duration_s": duration, "switches": out.switches}
        if math.isfinite(out.ku) and math.isfinite(out.tu):
            ku, tu = out.ku, out.tu
            result.relay_attempts.append({**attempt, "outcome": "oscillated"})
            break
        what, following = _next_relay(out, amplitude, centre, duration, u_lo, u_hi)
        result.relay_attempts.append({**attempt, "outcome": what})
        if following is None:
            break
        amplitude, centre, duration = following
    result.ku, result.tu = ku, tu
    tried = len(result.relay_attempts)
    if math.isfinite(ku) and math.isfinite(tu):
        # lattice origin: Ziegler-Nichols; the first trial runs Tyreus-Luyben (conservative)
        kp0, ti0 = 0.45 * ku, tu / 1.2
        result.rule = "tyreus-luyben, then ziegler-nichols" + (f" (relay attempt {tried})" if tried > 1 else "")
    else:
        kp0, ti0 = 0.2 * (u_hi - u_lo) / (p_hi - p_lo), 0.5
        result.rule = "range-fallback " + (f"({tried} relay attempts, none oscillated)" if tried
                                           else "(no rig time for a relay experiment)")
    ki0 = kp0 / ti0

    # gain bounds from the angle noise the relay experiments show
    result.noise = _noise(relay_phis)
    if result.noise > 0:
        result.kp_max = NOISE_FRACTION * (u_hi - u_lo) / result.noise
        result.ki_max = result.kp_max / dt
    if kp0 > result.kp_max or ki0 > result.ki_max:
        kp0, ki0 = min(kp0, result.kp_max), min(ki0, result.ki_max)
        result.rule += "; start lowered to the noise bound"
    result.initial = (kp0, ki0)

    # 2. compass search on the tuner's own training references
    refs = _training_references(rig, seed, n_trial, n_refs)
    cache: dict[tuple[int, int], float] = {}
    # per candidate that completed its trials, per trial: mean (ref - phi_start)^2, median |e|, median |ref - phi_start|
    hold: dict[tuple[int, int], list[tuple[float, float, float]]] = {}
    first_hold: list[tuple[float, float, float]] = []  # the same for the first trial on each reference

    def cost(ix: int, iy: int, step_log: float) -> float | None:
        key = (ix, iy)
        if key in cache:
            return cache[key]
        kp, ki = kp0 * math.exp(ix * step_log), ki0 * math.exp(iy * step_log)
        if kp > result.kp_max or ki > result.ki_max:
            result.beyond_bounds += 1
            cache[key] = math.inf
            return math.inf
        if b.left_s < n_refs * trial_s - 1e-9:
            return None
        pid = PID(kp=kp, ki=ki, kd=0.0, u_min=u_lo, u_max=u_hi)
        total, aborted, chatter, holds = 0.0, False, 0.0, []
        for ref in refs:
            rt = pid.runtime(dt)
            rt.reset()
            phis, us, ab = b.run(lambda k, phi, rt=rt, ref=ref: rt.step(phi, float(ref[k])), ref.size)
            if phis.size:
                still = np.abs(ref - phis[0])
                holds.append((float(np.mean(still ** 2)), float(np.median(np.abs(ref[:phis.size] - phis))), float(np.median(still))))
                if len(first_hold) < len(holds):
                    first_hold.append(holds[-1])
            if us.size > 1:
                chatter = max(chatter, float(np.mean(np.abs(np.diff(us)))) / (u_hi - u_lo))
            if ab:
                aborted = True
                c = ABORT_COST * (2.0 - phis.size / ref.size)
                break
            if chatter > CHATTER_LIMIT:
                result.chattered += 1
                c = math.inf
                break
            total += float(np.mean((phis - ref) ** 2))
        else:
            c = float(np.degrees(np.sqrt(total / len(refs))))
            hold[key] = holds
        cache[key] = c
        result.history.append({"kp": kp, "ki": ki, "cost": c if not aborted else math.inf, "aborted": aborted,
                               "chatter": chatter})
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
    holds = np.array(hold.get((cx, cy), first_hold)).reshape(-1, 3)
    if holds.size:
        result.hold_still_cost = float(np.degrees(np.sqrt(np.mean(holds[:, 0]))))
        result.best_median, result.hold_still_median = (float(v) for v in np.degrees(np.mean(holds[:, 1:], axis=0)))
        if not math.isfinite(result.best_cost):
            result.best_median = math.inf
    pid = PID(kp=kp, ki=ki, kd=0.0, u_min=u_lo, u_max=u_hi)
    pid.tuning = result
    if not (result.best_cost < HOLD_MARGIN * result.hold_still_cost or result.best_median < HOLD_MARGIN * result.hold_still_median):
        message = (f"tune_pid: the tuned PI (kp={kp:.4g}, ki={ki:.4g}) tracks its training references no better than holding "
                   f"the start angle: RMSE {result.best_cost:.4g} deg against {result.hold_still_cost:.4g} deg, median error "
                   f"{result.best_median:.4g} deg against {result.hold_still_median:.4g} deg (neither below {HOLD_MARGIN:g} x; "
                   f"{result.rule}; {result.trials} trials, {result.aborted} stopped at a limit, "
                   f"{result.chattered} rejected for chatter)")
        if on_poor == "raise":
            raise PoorTuningError(message, pid=pid)
        warnings.warn(message, TuningWarning, stacklevel=2)
    return pid
