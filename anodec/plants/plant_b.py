"""Plant B: a structurally different, unseen test plant (twin spec section 9).

A single-acting fiber-reinforced soft bending actuator (one chamber, no
antagonist) behind a long pneumatic line, with the same :class:`anodec.rig.Rig`
interface as the main twin (``dt = 0.01 s``, ``u`` in ``[-6, 6]``):

* desired pressure ``p_d = p_max (u + 6) / 12`` (``p_max = 1.5 bar``), so the
  whole input range maps to one chamber, ``u = -6`` vents it;
* 40 ms transport delay (2 m tube plus valve) and first-order lags that are
  faster when filling (``tau_fill = 60 ms``) than when exhausting
  (``tau_exh = 100 ms``);
* smooth rate-independent hysteresis: a Bouc-Wen state ``z`` on the
  normalised pressure ``x = p / p_max``,
  ``dz = A dx - beta |dx| z - gamma dx |z|`` (``n = 1``), ``z_max = A / (beta + gamma)``;
* creep: ``dx_c/dt = (x - x_c) / tau_c``;
* quasi-static bending angle
  ``theta_s = theta_max [x^1.3 - w z / z_max - k_c (x - x_c)]``;
* a resonant second-order mechanical stage
  ``theta'' = omega_n^2 (theta_s - theta) - 2 zeta omega_n theta'``
  (2.5 Hz, ``zeta = 0.15``);
* sensor: white noise (0.2 deg), quantisation (0.1 deg), 20 ms latency.

Differences from the main plant: smooth Bouc-Wen instead of Maxwell-slip,
dominant dead time, resonance, one-sided range, asymmetric fill/exhaust.

Output range. The actuator bends one way only. The declared range is
``phi_min = 0`` (straight, vented) to ``phi_max = theta_max = 1.5 rad``; the
steady states actually reachable lie in about ``[0.09, 1.41]`` rad
(``theta_max * w`` above 0 after venting on the falling branch, and
``theta_max (1 - w)`` at full pressure on the rising branch). The spec's PI
evaluation uses references ``0.75 +- 0.5`` rad, inside the reachable band.

Parameters and sources (tags as in the spec: [A] assumption, [L] literature
model form, [C] calibrated against the spec prototype):

============== ========= ========= ===================================================
parameter      value     unit      source
============== ========= ========= ===================================================
p_max          1.5       bar       [A] spec 9; typical for fiber-reinforced bending actuators
delay          0.040     s         [A] spec 9; 2 m tube plus valve
tau_fill       0.060     s         [A] spec 9
tau_exh        0.100     s         [A] spec 9; exhaust slower than fill
bw_A           1.0       -         [L] Bouc-Wen, de la Morena et al., Actuators 14(7):321, 2025
bw_beta        3.33      -         [L]+[C] spec 9; z_max = A/(beta+gamma) = 0.15
bw_gamma       3.33      -         [L]+[C] spec 9
theta_max      1.5       rad       [A] spec 9
exponent       1.3       -         [A] spec 9; stiffening pressure-angle map
w              0.06      -         [C] spec 9; hysteresis weight (loop ~15 % of span)
k_c            0.08      -         [C] spec 9; creep weight
tau_c          3.0       s         [C] spec 9; creep time constant
f_n            2.5       Hz        [A] spec 9; resonance of the bending finger
zeta           0.15      -         [A] spec 9; light damping, no antagonist
noise_deg      0.2       deg       [A] spec 9; e.g. a flex or IMU sensor
quant_deg      0.1       deg       [A] spec 9
latency        0.020     s         [A] spec 9
h              0.001     s         [A] 10 substeps per 10 ms period (omega_n h = 0.016)
============== ========= ========= ===================================================

``python -m anodec.plants.plant_b`` prints the acceptance measurements
(:func:`plant_b_checks`); ``docs/plant_b.md`` lists them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numba import njit

from ._sim import finite_command

__all__ = [
    "PlantBParams",
    "BendingActuatorTwin",
    "plant_b_reference",
    "plant_b_checks",
    "PLANT_B_OFFSET",
    "PLANT_B_AMPLITUDE",
]

#: centre and half-range of the spec's evaluation references (rad)
PLANT_B_OFFSET = 0.75
PLANT_B_AMPLITUDE = 0.5


def _p(value: float, unit: str, source: str, doc: str):
    return field(default=value, metadata={"unit": unit, "source": source, "doc": doc})


@dataclass(frozen=True)
class PlantBParams:
    """Physical parameters of Plant B (spec section 9). Pressures in bar gauge, else SI.

    Every field carries ``metadata`` with ``unit``, ``source`` and ``doc``
    (see the module docstring for the table).
    """

    p_max: float = _p(1.5, "bar", "[A] spec 9", "chamber pressure at u = u_max")
    delay: float = _p(0.040, "s", "[A] spec 9: 2 m tube plus valve", "transport delay of the command")
    tau_fill: float = _p(0.060, "s", "[A] spec 9", "pressure lag while filling")
    tau_exh: float = _p(0.100, "s", "[A] spec 9", "pressure lag while exhausting")
    bw_A: float = _p(1.0, "-", "[L] Bouc-Wen (de la Morena et al. 2025)", "Bouc-Wen A")
    bw_beta: float = _p(3.33, "-", "[L]+[C] spec 9", "Bouc-Wen beta")
    bw_gamma: float = _p(3.33, "-", "[L]+[C] spec 9", "Bouc-Wen gamma")
    theta_max: float = _p(1.5, "rad", "[A] spec 9", "angle scale (full bend)")
    exponent: float = _p(1.3, "-", "[A] spec 9", "exponent of the static pressure-angle map")
    w: float = _p(0.06, "-", "[C] spec 9", "hysteresis weight")
    k_c: float = _p(0.08, "-", "[C] spec 9", "creep weight")
    tau_c: float = _p(3.0, "s", "[C] spec 9", "creep time constant")
    f_n: float = _p(2.5, "Hz", "[A] spec 9", "natural frequency of the mechanical stage")
    zeta: float = _p(0.15, "-", "[A] spec 9", "damping ratio of the mechanical stage")
    noise_deg: float = _p(0.2, "deg", "[A] spec 9", "sensor white-noise std")
    quant_deg: float = _p(0.1, "deg", "[A] spec 9", "sensor quantisation step")
    latency: float = _p(0.020, "s", "[A] spec 9", "sensor latency")
    h: float = _p(0.001, "s", "[A] 10 substeps per period", "integration substep")

    @property
    def z_max(self) -> float:
        """Bouc-Wen saturation ``A / (beta + gamma)`` (n = 1)."""
        return self.bw_A / (self.bw_beta + self.bw_gamma)

    def to_dict(self) -> dict:
        """All fields as a plain dict (JSON-serialisable)."""
        return dataclasses.asdict(self)

    def hash(self) -> str:
        """SHA-256 (first 16 hex digits) of the canonical JSON of the parameters."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ---------------------------------------------------------------------------
# compiled kernel

(_PMAX, _UMIN, _UMAX, _AFILL, _AEXH, _BWA, _BWB, _BWG, _ZMAX, _THMAX, _EXP, _W, _KC, _ACREEP, _WN, _ZETA,
 _HH, _NPAR) = range(18)
# state: p, z, x_prev, x_c, theta, omega, t, delay index, latency index
_NSTATE = 9


@njit(cache=True)
def _run_b(s, ubuf, thbuf, pv, u_seq, nsub, phi_out, true_out, p_out):
    """Advance Plant B over ``len(u_seq)`` periods of ``nsub`` substeps (mutates the state).

    ``phi_out[k]``: the true angle ``len(thbuf)`` substeps before the end of
    period ``k`` (sensor latency, before noise); ``true_out[k]``: the true angle
    at the end; ``p_out[k]``: the chamber pressure at the end.
    """
    h = pv[_HH]
    nd = ubuf.shape[0]
    nl = thbuf.shape[0]
    wn2 = pv[_WN] * pv[_WN]
    c = 2.0 * pv[_ZETA] * pv[_WN]
    span = pv[_UMAX] - pv[_UMIN]
    for k in range(u_seq.shape[0]):
        u_cmd = u_seq[k]
        meas = 0.0
        for _ in range(nsub):
            if nd > 0:
                idx = int(s[7])
                u_del = ubuf[idx]
                ubuf[idx] = u_cmd
                idx += 1
                if idx >= nd:
                    idx = 0
                s[7] = idx
            else:
                u_del = u_cmd
            pd = pv[_PMAX] * (u_del - pv[_UMIN]) / span
            p = s[0]
            a = pv[_AFILL] if pd > p else pv[_AEXH]
            p = pd + (p - pd) * a  # exact first-order lag, direction-dependent time constant
            s[0] = p
            x = p / pv[_PMAX]
            dx = x - s[2]
            s[2] = x
            z = s[1]
            z += pv[_BWA] * dx - pv[_BWB] * abs(dx) * z - pv[_BWG] * dx * abs(z)
            if z > pv[_ZMAX]:
                z = pv[_ZMAX]
            elif z < -pv[_ZMAX]:
                z = -pv[_ZMAX]
            s[1] = z
            xc = x + (s[3] - x) * pv[_ACREEP]
            s[3] = xc
            xp = x if x > 0.0 else 0.0
            th_s = pv[_THMAX] * (xp ** pv[_EXP] - pv[_W] * z / pv[_ZMAX] - pv[_KC] * (x - xc))
            th = s[4]
            om = s[5]
            om = om + h * (wn2 * (th_s - th) - c * om)  # semi-implicit Euler
            th = th + h * om
            s[4] = th
            s[5] = om
            s[6] += h
            if nl > 0:
                j = int(s[8])
                meas = thbuf[j]
                thbuf[j] = th
                j += 1
                if j >= nl:
                    j = 0
                s[8] = j
            else:
                meas = th
        phi_out[k] = meas
        true_out[k] = s[4]
        p_out[k] = s[0]


def _pack(q: PlantBParams, u_min: float, u_max: float) -> np.ndarray:
    pv = np.zeros(_NPAR)
    pv[_PMAX], pv[_UMIN], pv[_UMAX] = q.p_max, u_min, u_max
    pv[_AFILL] = math.exp(-q.h / q.tau_fill)
    pv[_AEXH] = math.exp(-q.h / q.tau_exh)
    pv[_BWA], pv[_BWB], pv[_BWG], pv[_ZMAX] = q.bw_A, q.bw_beta, q.bw_gamma, q.z_max
    pv[_THMAX], pv[_EXP], pv[_W], pv[_KC] = q.theta_max, q.exponent, q.w, q.k_c
    pv[_ACREEP] = math.exp(-q.h / q.tau_c)
    pv[_WN], pv[_ZETA], pv[_HH] = 2.0 * math.pi * q.f_n, q.zeta, q.h
    return pv


class BendingActuatorTwin:
    """Plant B, a single-acting soft bending actuator, implementing :class:`anodec.rig.Rig`.

    Parameters
    ----------
    seed : int
        Seeds the sensor noise and (with ``randomize``) the parameter draw via
        ``numpy.random.SeedSequence(seed).spawn(3)``; no global RNG.
    params : PlantBParams, optional
        Parameters (default: the spec's nominal values).
    randomize : bool
        Draw +-10 % on ``tau_fill``, ``tau_exh``, ``f_n``, ``zeta``, ``w`` and ``k_c``.
    precondition_time : float
        Seconds of ``u = u_max`` held in :meth:`reset` (3 s, as the main twin).

    Attributes
    ----------
    dt, u_min, u_max, phi_min, phi_max : float
        0.01 s, -6, 6 (the main twin's command range, mapped onto 0..p_max),
        0 and 1.5 rad (one-sided range, see the module docstring).
    params : PlantBParams
    param_hash : str
    last_pressure : float
        Chamber pressure (bar) at the last sample.

    Notes
    -----
    Timing is the Rig's: ``phi_0 = reset()``, ``phi_{k+1} = step(u_k)``.
    Every :meth:`reset` restarts from one canonical rest state (vented,
    straight, no hysteresis or creep memory, delay line full of ``u_min``),
    then holds ``u_max``; the noise of the ``n``-th reset comes from the
    sensor stream's ``n``-th child, so a trial does not depend on what ran
    before it.
    """

    dt: float = 0.01
    u_min: float = -6.0
    u_max: float = 6.0
    phi_min: float = 0.0
    phi_max: float = 1.5

    def __init__(
        self,
        seed: int = 0,
        *,
        params: PlantBParams | None = None,
        randomize: bool = False,
        precondition_time: float = 3.0,
    ) -> None:
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not math.isfinite(precondition_time) or precondition_time < 0:
            raise ValueError(f"precondition_time must be a finite number >= 0 s, got {precondition_time!r}")
        self.seed = int(seed)
        self._ss_params, self._ss_sensor, _ = np.random.SeedSequence(self.seed).spawn(3)
        q = params if params is not None else PlantBParams()
        if not isinstance(q, PlantBParams):
            raise TypeError(f"params must be a PlantBParams, got {type(q).__name__}")
        if randomize:
            g = np.random.default_rng(self._ss_params)
            q = dataclasses.replace(q, **{n: getattr(q, n) * g.uniform(0.9, 1.1)
                                          for n in ("tau_fill", "tau_exh", "f_n", "zeta", "w", "k_c")})
        for name in ("p_max", "tau_fill", "tau_exh", "tau_c", "f_n", "h", "theta_max", "bw_A"):
            if not getattr(q, name) > 0:
                raise ValueError(f"PlantBParams.{name} must be > 0, got {getattr(q, name)!r}")
        for name in ("delay", "latency", "noise_deg", "quant_deg", "zeta", "w", "k_c", "bw_beta", "bw_gamma"):
            if not getattr(q, name) >= 0:
                raise ValueError(f"PlantBParams.{name} must be >= 0, got {getattr(q, name)!r}")
        self.randomize = bool(randomize)
        self.params = q
        self.param_hash = q.hash()
        self._pv = _pack(q, self.u_min, self.u_max)
        self._nsub = int(round(self.dt / q.h))
        if self._nsub < 1 or abs(self._nsub * q.h - self.dt) > 1e-12:
            raise ValueError(f"dt={self.dt} must be a multiple of params.h={q.h}")
        self._ndelay = int(round(q.delay / q.h))
        self._nlat = int(round(q.latency / q.h))
        self._quant = math.radians(q.quant_deg)
        self._noise_std = math.radians(q.noise_deg)
        self.precondition_time = float(precondition_time)
        self._n_resets = 0
        self._ready = False
        self.last_pressure = 0.0
        self._b1 = (np.zeros(1), np.zeros(1), np.zeros(1))
        self._u1 = np.zeros(1)

    def meta(self) -> dict:
        """Metadata for a :class:`anodec.data.Recording` made on this plant."""
        return {"source": "twin", "plant": "plant_b", "seed": self.seed, "param_hash": self.param_hash,
                "randomize": self.randomize, "plant_b_params": self.params.to_dict(),
                "precondition_s": self.precondition_time}

    # -- internals -----------------------------------------------------------------
    def _fresh_state(self) -> None:
        self._s = np.zeros(_NSTATE)
        self._ubuf = np.full(self._ndelay, self.u_min)
        self._thbuf = np.zeros(self._nlat)

    def _advance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = u.shape[0]
        meas, true, p = np.empty(n), np.empty(n), np.empty(n)
        _run_b(self._s, self._ubuf, self._thbuf, self._pv, u, self._nsub, meas, true, p)
        return meas, true, p

    def _measure(self, phi: np.ndarray) -> np.ndarray:
        noise = self._noise_rng.standard_normal(phi.shape[0])
        y = phi + self._noise_std * noise
        if self._quant > 0:
            y = np.round(y / self._quant) * self._quant
        return y

    # -- Rig protocol ----------------------------------------------------------------
    def reset(self, precondition: bool = True, *, trial: int | None = None) -> float:
        """Restart from rest, hold ``u = u_max`` for ``precondition_time`` s, return the first angle.

        Parameters
        ----------
        precondition : bool
            If False, start vented and straight at rest (``phi = 0``).
        trial : int, optional
            Index of the noise stream; default: the number of earlier resets.

        Returns
        -------
        float
            Measured angle ``phi_0`` (rad), about 1.37 rad after preconditioning.
        """
        n = self._n_resets if trial is None else int(trial)
        if n < 0:
            raise ValueError(f"trial must be >= 0, got {trial!r}")
        self._n_resets = n + 1
        self._noise_rng = np.random.default_rng(
            np.random.SeedSequence(self._ss_sensor.entropy, spawn_key=self._ss_sensor.spawn_key + (1, n)))
        self._fresh_state()
        n_pre = int(round(self.precondition_time / self.dt)) if precondition else 0
        self._s[6] = -n_pre * self.dt
        if n_pre:
            meas, _, p = self._advance(np.full(n_pre, self.u_max))
            phi0 = meas[-1]
            self.last_pressure = float(p[-1])
        else:
            phi0 = 0.0
            self.last_pressure = 0.0
        self._s[6] = 0.0
        self._ready = True
        return float(self._measure(np.array([phi0]))[0])

    def step(self, u: float) -> float:
        """Apply ``u`` (clipped to ``[u_min, u_max]``) for one period; return the measured angle (rad).

        Parameters
        ----------
        u : float
            Command; NaN or inf is rejected (ValueError, nothing applied).

        Returns
        -------
        float
        """
        if not self._ready:
            raise RuntimeError("BendingActuatorTwin.step() called before reset()")
        u = finite_command(u, "BendingActuatorTwin")
        self._u1[0] = min(max(u, self.u_min), self.u_max)
        meas, true, p = self._b1
        _run_b(self._s, self._ubuf, self._thbuf, self._pv, self._u1, self._nsub, meas, true, p)
        self.last_pressure = float(p[0])
        return float(self._measure(meas)[0])

    @property
    def t(self) -> float:
        """Time since ``reset()`` returned (s)."""
        return float(self._s[6]) if self._ready else 0.0

    @property
    def true_angle(self) -> float:
        """The simulated (noise-free, undelayed) bending angle now (rad)."""
        return float(self._s[4]) if self._ready else 0.0

    def simulate_open_loop(self, u, *, precondition: bool = True, trial: int | None = None,
                           measured: bool = True) -> np.ndarray:
        """Reset, then apply a whole input sequence in one compiled call.

        Identical to ``[reset()] + [step(u_k) for u_k in u]`` with the same trial index.

        Parameters
        ----------
        u : array_like, shape (N,)
            Commands, clipped to ``[u_min, u_max]``.
        precondition : bool
            As in :meth:`reset`.
        trial : int, optional
            Noise stream index.
        measured : bool
            False: the true angle at the sample times (no latency, noise or quantisation).

        Returns
        -------
        numpy.ndarray, shape (N + 1,)
        """
        u = np.asarray(u, float)
        if u.ndim != 1:
            raise ValueError(f"u must be 1-D, got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError("u contains NaN or inf")
        u = np.ascontiguousarray(np.clip(u, self.u_min, self.u_max))
        phi0 = self.reset(precondition=precondition, trial=trial)
        true0 = self._s[4]
        meas, true, p = self._advance(u)
        if len(u):
            self.last_pressure = float(p[-1])
        if measured:
            return np.concatenate([[phi0], self._measure(meas)])
        return np.concatenate([[true0], true])


# ---------------------------------------------------------------------------
# references and acceptance checks

def plant_b_reference(family: str, index: int, duration: float = 30.0, dt: float = 0.01) -> np.ndarray:
    """Evaluation reference for Plant B: spec section-8 families at offset 0.75 rad, amplitude 0.5 rad.

    Parameters
    ----------
    family : {"step", "spline"}
        ``step``: levels ``U(0.25, 1.25)`` held ``U(0.5, 2)`` s; ``spline``:
        clamped cubic through knots ``U(0.25, 1.25)`` every ``U(0.5, 1.5)`` s
        (clipped to the band).
    index : int
        Draw index (``numpy.random.default_rng([2026, family_id, index])``).
    duration, dt : float
        Trial length and sample period (s).

    Returns
    -------
    numpy.ndarray
        ``round(duration / dt)`` reference angles (rad).
    """
    from ..signals import spline_reference, time_grid

    fams = {"step": 0, "spline": 1}
    if family not in fams:
        raise ValueError(f"family must be one of {sorted(fams)}, got {family!r}")
    if int(index) != index or index < 0:
        raise ValueError(f"index must be a non-negative integer, got {index!r}")
    rng = np.random.default_rng([2026, fams[family], int(index)])
    t = time_grid(duration, dt)
    lo, hi = PLANT_B_OFFSET - PLANT_B_AMPLITUDE, PLANT_B_OFFSET + PLANT_B_AMPLITUDE
    if family == "step":
        ref = np.empty(t.size)
        start = 0.0
        while start < t[-1] + dt:
            end = start + rng.uniform(0.5, 2.0)
            ref[(t >= start - 1e-12) & (t < end - 1e-12)] = rng.uniform(lo, hi)
            start = end
        return ref
    times, values = [0.0], [rng.uniform(lo, hi)]
    while times[-1] < t[-1]:
        times.append(times[-1] + rng.uniform(0.5, 1.5))
        values.append(rng.uniform(lo, hi))
    return np.clip(spline_reference(t, times, values), lo, hi)


def _loop_width(tw: BendingActuatorTwin, period: float) -> float:
    """Hysteresis loop width at u = 0 over the angle span, full-range triangle of ``period`` s, 2nd cycle."""
    n = int(round(2 * period / tw.dt))
    t = np.arange(n) * tw.dt
    tri = 6.0 * (2.0 / np.pi) * np.arcsin(np.sin(2 * np.pi * t / period - np.pi / 2))
    y = tw.simulate_open_loop(tri, precondition=False, measured=False)[1:]
    sel = t >= period
    uu, yy = tri[sel], y[sel]
    du = np.gradient(uu)
    up, dn = du > 0, du < 0
    y_up = np.interp(0.0, uu[up][np.argsort(uu[up])], yy[up][np.argsort(uu[up])])
    y_dn = np.interp(0.0, uu[dn][np.argsort(uu[dn])], yy[dn][np.argsort(uu[dn])])
    return float(abs(y_dn - y_up) / (yy.max() - yy.min()))


def _step_response(tw: BendingActuatorTwin) -> tuple[float, float]:
    """Overshoot (fraction) and t90 (s, from the command step) of the true angle for u: -6 -> 0.

    Starts at rest, vented; ``u = -6`` for 1 s, then ``u = 0``. The final
    value is the angle 2 s after the step (ringing decayed to ~1 %; creep is
    part of the response after that).
    """
    n0, n1 = 100, 200
    u = np.concatenate([np.full(n0, -6.0), np.zeros(n1)])
    y = tw.simulate_open_loop(u, precondition=False, measured=False)  # y[k] at t_k, u[k] from t_k
    y0, seg = y[n0], y[n0:]
    final = seg[-1]
    over = max(0.0, (seg.max() - final) / (final - y0))
    t90 = float(np.argmax(seg >= y0 + 0.9 * (final - y0))) * tw.dt
    return float(over), t90


def plant_b_checks(n_refs: int = 4, duration: float = 30.0) -> dict[str, float]:
    """Measure Plant B against the spec's section-9 prototype numbers (nominal plant, seed 0).

    Parameters
    ----------
    n_refs : int
        References per family for the PI check.
    duration : float
        PI trial length (s); the RMSE is taken over ``t >= 1 s`` (spec section 8).

    Returns
    -------
    dict
        ``loop_width`` (fraction of span, full-range triangle, 40 s period; spec
        0.15), ``overshoot`` (fraction; spec 0.28), ``t90_s`` (spec 0.23),
        ``pi_step_deg`` and ``pi_spline_deg`` (mean RMSE, spec 10-13 and 6-8),
        ``phi0`` (angle after reset).
    """
    from ..controllers import PID
    from ..metrics import rmse_deg
    from ..pipeline import evaluate

    tw = BendingActuatorTwin(0)
    out: dict[str, float] = {"loop_width": _loop_width(tw, 40.0)}
    out["overshoot"], out["t90_s"] = _step_response(tw)
    pi = PID(kp=2.0, ki=30.0, kd=0.0)
    skip = int(round(1.0 / tw.dt))
    for fam in ("step", "spline"):
        vals = []
        for i in range(n_refs):
            tr = evaluate(tw, pi, plant_b_reference(fam, i, duration, tw.dt))
            vals.append(rmse_deg(tr.phi[skip:], tr.reference[skip:]))  # pyright: ignore[reportOptionalSubscript]
        out[f"pi_{fam}_deg"] = float(np.mean(vals))
    out["phi0"] = BendingActuatorTwin(0).reset()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the section-9 acceptance measurements."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m anodec.plants.plant_b", description=main.__doc__)
    ap.add_argument("--n-refs", type=int, default=4, help="references per family for the PI check")
    args = ap.parse_args(argv)
    for k, v in plant_b_checks(args.n_refs).items():
        print(f"{k:>14s}: {v:.4g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
