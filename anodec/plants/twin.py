"""Digital twin of the paper's pneumatic arm (Setup 1 and Setup 2).

(About 740 lines, one job: the twin, from its parameters through the numba simulation to the ``Rig`` class; the
spec it follows is ``docs/twin.md``.)

An antagonistic pair of Festo DMSP-10-250 pneumatic artificial muscles (PAMs)
drives a hinge joint through a belt on a pulley (paper Sec. II and V-A). The
twin follows the researched twin spec (``shared/design/twin-spec.md`` beside the repository) (v0.1, sections 0-8):

* static muscle force: Sarosi-type surface fitted to the Martens & Boblan
  DMSP-10-250 force map, linear extrapolation for extension (eps < 0);
* kinematics ``eps_{1,2} = eps0 +- r phi / L0``, joint torque ``r (F1 - F2)``;
* rate-independent hysteresis: Maxwell-slip, 6 elements per muscle, slip
  force proportional to pressure;
* creep: generalized Maxwell (standard linear solid), two branches per muscle;
* pressure loop (MPYE valve + 200 Hz pressure controller, lumped): mean
  pressure coupling ``p_d = p_m +- u/2`` clipped to 0-6 bar, transport delay,
  first-order lag with ISO 6358 flow limits, polytropic volume term;
* joint: inertia, viscous and Coulomb friction, gravity (Setup 2: 0.6 kg at
  0.25 m), stiff damped end stops at +-1 rad;
* MLX90316 angle sensor: per-seed offset, white noise, 12-bit quantisation,
  latency; external disturbance torques (pokes, grab-and-hold) for Fig. 6.

The 1 ms integration loop is compiled with numba. Each parameter carries its
value, unit and source in :class:`TwinParams` (``dataclasses.fields(...)``
metadata); ``python -m anodec.paper.calibration --param-table`` prints them and
``python -m anodec.paper.calibration --calibration-table`` measures the calibration
targets of spec section 8 and writes them to ``docs/twin.md``.

Deviations from the spec (each an improvement or a clarification, see
``docs/twin.md``): ``reset()`` always restarts from one canonical rest state
before the 3 s preconditioning (the spec's slow creep branch, tau = 12 s,
would otherwise carry memory from the previous trial into the next; the paper
assumes a trial-invariant initial state), the end stop damps only outward
motion so it never glues the arm to the stop, pressures are bounded to
``[0, p_s]`` gauge (a vented muscle cannot go below atmosphere), and the
sensor latency is fixed at 2 ms inside the spec's 0-5 ms range.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np
from numba import njit

from ._sim import finite_command

__all__ = [
    "TwinParams",
    "Disturbance",
    "PneumaticArmTwin",
    "sarosi_force",
    "setup_params",
    "param_table_markdown",
    "static_angle",
]


def _p(value: Any, unit: str, source: str, doc: str) -> Any:
    return field(default=value, metadata={"unit": unit, "source": source, "doc": doc})


@dataclass(frozen=True)
class TwinParams:
    """Physical parameters of the twin. Units SI except pressures (bar gauge).

    Every field has ``metadata`` with ``unit``, ``source`` and ``doc``. Source tags:
    [M] measured on a DMSP-10-250, [D] datasheet, [L] literature model form,
    [A] assumption, [C] calibrated, [P] paper. See :func:`param_table_markdown`.
    """

    # static force map (Martens & Boblan 2017, App. A2, refit by the spec)
    a: float = _p(-2.4211, "N/bar", "[M] Martens & Boblan 2017 refit", "Sarosi coefficient a")
    b: float = _p(164.85, "N", "[M] Martens & Boblan 2017 refit", "Sarosi coefficient b")
    c: float = _p(-0.4278, "1/%", "[M] Martens & Boblan 2017 refit", "Sarosi coefficient c")
    d: float = _p(-2.9071, "N/(bar %)", "[M] Martens & Boblan 2017 refit", "Sarosi coefficient d")
    e: float = _p(91.407, "N/bar", "[M] Martens & Boblan 2017 refit", "Sarosi coefficient e")
    f: float = _p(-200.65, "N", "[M] Martens & Boblan 2017 refit", "Sarosi coefficient f")
    force_scale: float = _p(1.0, "-", "[A] in [1, 1.26] (map 498 N vs datasheet 630 N)", "scale s_F on the force map")
    # geometry
    L0: float = _p(0.25, "m", "[D] DMSP-10-250 nominal length", "muscle length")
    D0: float = _p(0.010, "m", "[D] DMSP-10 inner diameter", "muscle diameter")
    r: float = _p(0.020, "m", "[A] pulley radius, gives +-1 rad in the 25 % stroke", "pulley radius")
    eps0: float = _p(0.055, "-", "[A] pre-contraction at phi=0", "contraction at phi = 0")
    # hysteresis (Maxwell-slip)
    f_h: float = _p(1.0, "N/bar", "[L] Vo-Minh 2011 form, [C] spec prototype", "slip force per bar (sum over elements)")
    p_h0: float = _p(0.5, "bar", "[C] spec prototype", "slip force offset pressure")
    x_h: float = _p(1.5e-3, "m", "[C] spec prototype", "break-away displacement of the last element")
    # creep (standard linear solid, 2 branches)
    k_v1: float = _p(2500.0, "N/m", "[M] Bazina creep 7-19 %, [C]", "fast creep branch stiffness")
    k_v2: float = _p(600.0, "N/m", "[C] spec prototype", "slow creep branch stiffness")
    tau_v1: float = _p(0.8, "s", "[M] Bazina tau 0.53-1.0 s", "fast creep time constant")
    tau_v2: float = _p(12.0, "s", "[C] spec prototype", "slow creep time constant")
    # pressure loop
    p_m: float = _p(3.0, "bar", "[A] spec; u in [-6, 6] then spans 0-6 bar", "mean pressure")
    p_max: float = _p(6.0, "bar", "[P] feasible 0-6 bar per muscle", "desired-pressure clip")
    p_supply: float = _p(8.0, "bar", "[P] supply 8 bar", "supply pressure")
    delay: float = _p(0.010, "s", "[A] ROS + one 200 Hz cycle", "command transport delay")
    tau_p: float = _p(0.015, "s", "[A] closed pressure loop", "pressure loop time constant")
    kappa: float = _p(1.4, "-", "[L] adiabatic air", "polytropic exponent")
    R0: float = _p(70.0, "bar/s", "[D, not verified] MPYE-5-M5 Q_N ~ 100 l/min into ~40 ml", "max pressure rate")
    V_dead: float = _p(10e-6, "m^3", "[A] tubing and fittings", "dead volume")
    A0: float = _p(8.75e-4, "m^2", "[M] dF/dp at eps=0 (virtual work)", "effective area")
    # joint
    inertia: float = _p(0.007, "kg m^2", "[A] 0.2 kg, 0.3 m arm + pulley", "joint inertia (Setup 1)")
    damping: float = _p(0.6, "N m s/rad", "[C] rubber damping, Setup-2 PI stability", "viscous damping")
    tau_c: float = _p(0.02, "N m", "[A]", "Coulomb friction torque")
    omega_c: float = _p(0.01, "rad/s", "[A] tanh smoothing of Coulomb friction", "Coulomb smoothing speed")
    load_mass: float = _p(0.0, "kg", "[P] Setup 2: 0.6 kg", "load mass")
    load_arm: float = _p(0.25, "m", "[P] Setup 2: 0.25 m", "load lever arm")
    arm_mass: float = _p(0.2, "kg", "[A]", "lower-arm mass")
    arm_com: float = _p(0.15, "m", "[A]", "lower-arm centre of mass")
    gravity_on: float = _p(0.0, "-", "[P] Setup 1: horizontal (0), Setup 2: vertical (1)", "gravity switch")
    phi_g: float = _p(0.0, "rad", "[A] spec default: arm hangs at phi = 0", "gravity angle offset")
    phi_stop: float = _p(1.0, "rad", "[P] range +-1 rad", "end-stop angle")
    k_stop: float = _p(300.0, "N m/rad", "[A]", "end-stop stiffness")
    d_stop: float = _p(2.0, "N m s/rad", "[A]", "end-stop damping (outward motion only)")
    # sensor
    sensor_bits: int = _p(12, "bit", "[D] MLX90316 12-bit over 360 deg", "quantisation resolution")
    sensor_noise_deg: float = _p(0.05, "deg", "[A] datasheet figure not retrieved", "white noise std")
    sensor_offset_deg: float = _p(0.35, "deg", "[D] 10-bit thermal accuracy", "per-seed offset bound U(+-)")
    sensor_latency: float = _p(0.002, "s", "[A] in spec range 0-5 ms", "sensor latency")
    # integration
    h: float = _p(0.001, "s", "[C] spec: converged vs 0.25 ms", "integration substep")
    n_slip: int = _p(6, "-", "[L]", "Maxwell-slip elements per muscle")

    @property
    def gravity_torque(self) -> float:
        """Amplitude ``g (m_L l_L + m_a l_a)`` of the gravity torque in N m (0 in Setup 1)."""
        return float(self.gravity_on) * 9.81 * (self.load_mass * self.load_arm + self.arm_mass * self.arm_com)

    @property
    def total_inertia(self) -> float:
        """Joint inertia including the load point mass, kg m^2."""
        return self.inertia + self.load_mass * self.load_arm**2

    def to_dict(self) -> dict:
        """All fields as a plain dict (JSON-serialisable)."""
        return dataclasses.asdict(self)

    def hash(self) -> str:
        """SHA-256 (first 16 hex digits) of the canonical JSON of the parameters."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def setup_params(setup: int, **overrides) -> TwinParams:
    """Nominal parameters of Setup 1 (horizontal, no load) or Setup 2 (vertical, 0.6 kg at 0.25 m).

    Parameters
    ----------
    setup : {1, 2}
        The paper's setup number.
    **overrides
        Field values replacing the nominal ones.

    Returns
    -------
    TwinParams
    """
    if setup not in (1, 2):
        raise ValueError(f"setup must be 1 or 2, got {setup!r}")
    base: dict[str, Any] = {} if setup == 1 else {"load_mass": 0.6, "gravity_on": 1.0}
    names = {f.name for f in dataclasses.fields(TwinParams)}
    bad = sorted(set(overrides) - names)
    if bad:
        raise ValueError(f"unknown TwinParams field(s) {bad}; known: {sorted(names)}")
    base.update(overrides)
    return TwinParams(**base)


@dataclass(frozen=True)
class Disturbance:
    """An external torque on the joint, active on ``[t_start, t_start + duration)`` s after ``reset()``.

    The torque is ``torque - stiffness (phi - position) - damping * omega``.
    A poke is a short constant torque; a grab-and-hold is a stiff spring that
    holds the arm where it was grabbed (``position=None``) or at ``position``.

    Parameters
    ----------
    t_start : float
        Start time in seconds since ``reset()`` returned.
    duration : float
        Length in seconds (> 0).
    torque : float
        Constant torque in N m.
    stiffness : float
        Spring stiffness in N m/rad (0: no spring).
    damping : float
        Damping in N m s/rad of the hand/stick.
    position : float or None
        Spring rest angle (rad); ``None``: the angle at ``t_start``.
    """

    t_start: float
    duration: float
    torque: float = 0.0
    stiffness: float = 0.0
    damping: float = 0.0
    position: float | None = None

    def __post_init__(self) -> None:
        for name in ("t_start", "duration", "torque", "stiffness", "damping"):
            v = getattr(self, name)
            if not math.isfinite(float(v)):
                raise ValueError(f"Disturbance.{name} must be finite, got {v!r}")
        if self.duration <= 0:
            raise ValueError(f"Disturbance.duration must be > 0 s, got {self.duration!r}")
        if self.stiffness < 0 or self.damping < 0:
            raise ValueError(f"Disturbance stiffness/damping must be >= 0, got {self.stiffness!r}, {self.damping!r}")

    @classmethod
    def poke(cls, t_start: float, torque: float = 1.5, duration: float = 0.1) -> "Disturbance":
        """A short push with a stick: ``torque`` N m for ``duration`` s (default 1.5 N m, 0.1 s)."""
        return cls(t_start, duration, torque=torque)

    @classmethod
    def grab(
        cls, t_start: float, duration: float = 0.8, stiffness: float = 40.0, damping: float = 1.0,
        position: float | None = None,
    ) -> "Disturbance":
        """Grab the end effector and hold it (a stiff hand spring, default 40 N m/rad, 0.8 s)."""
        return cls(t_start, duration, stiffness=stiffness, damping=damping, position=position)

    def as_row(self) -> list[float]:
        pos = np.nan if self.position is None else float(self.position)
        return [self.t_start, self.t_start + self.duration, self.torque, self.stiffness, self.damping, pos]


def sarosi_force(p: np.ndarray | float, eps: np.ndarray | float, params: TwinParams | None = None) -> np.ndarray:
    """Static DMSP-10-250 force (N) at gauge pressure ``p`` (bar) and contraction ``eps`` (-).

    ``F = max(0, (a p + b) exp(c k) + d p k + e p + f)`` with ``k = 100 eps``,
    extrapolated linearly in ``k`` for ``eps < 0``, times ``force_scale``.
    """
    q = params or TwinParams()
    p = np.asarray(p, float)
    k = 100.0 * np.asarray(eps, float)
    kp = np.maximum(k, 0.0)
    f_pos = (q.a * p + q.b) * np.exp(q.c * kp) + q.d * p * kp + q.e * p + q.f
    f0 = (q.a * p + q.b) + q.e * p + q.f
    slope = (q.a * p + q.b) * q.c + q.d * p
    f = np.where(k >= 0, f_pos, f0 + slope * k)
    return q.force_scale * np.maximum(f, 0.0)


# ---------------------------------------------------------------------------
# compiled kernel

# indices into the packed parameter vector
(_A, _B, _C, _D, _E, _F, _SF, _L0, _R, _EPS0, _D0, _FH, _PH0, _XH, _KV1, _KV2, _TV1, _TV2, _PM, _PMAX,
 _PS, _TAUP, _KAPPA, _R0, _VD, _A0, _I, _BD, _TC, _WC, _G, _PHIG, _PHIS, _KS, _DS, _HH, _NPAR) = range(37)

# state vector: phi, omega, p1, p2, t, delay-buffer index, last true phi sample
_NSTATE = 6


@njit(cache=True)
def _psi(sigma):
    if sigma <= 0.3:
        return 1.0
    z = (sigma - 0.3) / 0.7
    if z >= 1.0:
        return 0.0
    return math.sqrt(1.0 - z * z)


@njit(cache=True)
def _sarosi(pv, p, eps):
    k = 100.0 * eps
    ab = pv[_A] * p + pv[_B]
    if k >= 0.0:
        fs = ab * math.exp(pv[_C] * k) + pv[_D] * p * k + pv[_E] * p + pv[_F]
    else:
        fs = ab + pv[_E] * p + pv[_F] + k * (ab * pv[_C] + pv[_D] * p)
    if fs < 0.0:
        fs = 0.0
    return pv[_SF] * fs


@njit(cache=True)
def _run(x, slip, xi, ubuf, pv, dist, u_seq, nsub, meas_sub, phi_out, p_out):
    """Advance the plant over ``len(u_seq)`` control periods of ``nsub`` substeps each.

    Writes the true angle at substep ``meas_sub`` of each period into ``phi_out``
    and the muscle pressures at the period end into ``p_out``. Mutates the state.
    """
    h = pv[_HH]
    r = pv[_R]
    L0 = pv[_L0]
    nslip = slip.shape[1]
    nd = ubuf.shape[0]
    vol0 = pv[_VD] + math.pi * pv[_D0] ** 2 * L0 / 4.0
    ndist = dist.shape[0]
    inv_i = 1.0 / pv[_I]
    lag = math.exp(-h / pv[_TAUP])
    damp = 1.0 / (1.0 + h * pv[_BD] * inv_i)
    for k in range(u_seq.shape[0]):
        u_cmd = u_seq[k]
        for s in range(nsub):
            if nd > 0:
                idx = int(x[5])
                u_del = ubuf[idx]
                ubuf[idx] = u_cmd
                idx += 1
                if idx >= nd:
                    idx = 0
                x[5] = idx
            else:
                u_del = u_cmd
            phi = x[0]
            om = x[1]
            tau_m = 0.0
            for j in range(2):
                sgn = 1.0 if j == 0 else -1.0
                pd = pv[_PM] + sgn * 0.5 * u_del
                if pd < 0.0:
                    pd = 0.0
                elif pd > pv[_PMAX]:
                    pd = pv[_PMAX]
                p = x[2 + j]
                eps = pv[_EPS0] + sgn * r * phi / L0
                deps = sgn * r * om / L0
                vol = vol0 + pv[_A0] * L0 * (eps - 2.0 * eps * eps)
                dvol = pv[_A0] * L0 * (1.0 - 4.0 * eps) * deps
                pa = p + 1.0
                r_up = pv[_R0] * _psi(pa / (pv[_PS] + 1.0))
                r_dn = pv[_R0] * pa / (pv[_PS] + 1.0) * _psi(1.0 / pa)
                rate = (pd - p) / pv[_TAUP]
                if rate > r_up:
                    p = p + h * r_up
                elif rate < -r_dn:
                    p = p - h * r_dn
                else:  # exact update of the linear lag (no overshoot of p_d)
                    p = pd + (p - pd) * lag
                p -= h * pv[_KAPPA] * pa * dvol / vol
                if p < 0.0:
                    p = 0.0
                elif p > pv[_PS]:
                    p = pv[_PS]
                x[2 + j] = p
                xj = eps * L0
                fh = 0.0
                for i in range(nslip):
                    fh += slip[j, i]
                fv = pv[_KV1] * (xj - xi[j, 0]) + pv[_KV2] * (xj - xi[j, 1])
                fj = _sarosi(pv, p, eps) - fh - fv
                if fj < 0.0:
                    fj = 0.0
                tau_m += sgn * r * fj
            tau = tau_m - pv[_TC] * math.tanh(om / pv[_WC])
            tau -= pv[_G] * math.sin(phi + pv[_PHIG])
            if phi > pv[_PHIS]:
                tau -= pv[_KS] * (phi - pv[_PHIS])
                if om > 0.0:
                    tau -= pv[_DS] * om
            elif phi < -pv[_PHIS]:
                tau -= pv[_KS] * (phi + pv[_PHIS])
                if om < 0.0:
                    tau -= pv[_DS] * om
            t = x[4]
            for q in range(ndist):
                if dist[q, 0] <= t < dist[q, 1]:
                    if dist[q, 3] > 0.0 and math.isnan(dist[q, 5]):
                        dist[q, 5] = phi
                    tau += dist[q, 2] - dist[q, 4] * om
                    if dist[q, 3] > 0.0:
                        tau -= dist[q, 3] * (phi - dist[q, 5])
            om_new = (om + h * tau * inv_i) * damp  # viscous damping implicit
            phi_new = phi + h * om_new
            x[0] = phi_new
            x[1] = om_new
            x[4] = t + h
            dphi = phi_new - phi
            for j in range(2):
                sgn = 1.0 if j == 0 else -1.0
                dx = sgn * r * dphi
                fsum = pv[_FH] * (x[2 + j] + pv[_PH0]) / nslip
                for i in range(nslip):
                    ki = fsum / ((i + 1) * pv[_XH] / nslip)
                    fi = slip[j, i] + ki * dx
                    if fi > fsum:
                        fi = fsum
                    elif fi < -fsum:
                        fi = -fsum
                    slip[j, i] = fi
                xj = (pv[_EPS0] + sgn * r * phi_new / L0) * L0
                xi[j, 0] = xj + (xi[j, 0] - xj) * math.exp(-h / pv[_TV1])
                xi[j, 1] = xj + (xi[j, 1] - xj) * math.exp(-h / pv[_TV2])
            if s == meas_sub:
                phi_out[k] = phi_new
        p_out[k, 0] = x[2]
        p_out[k, 1] = x[3]


def _pack(q: TwinParams) -> np.ndarray:
    pv = np.zeros(_NPAR)
    pv[[_A, _B, _C, _D, _E, _F, _SF]] = [q.a, q.b, q.c, q.d, q.e, q.f, q.force_scale]
    pv[[_L0, _R, _EPS0, _D0]] = [q.L0, q.r, q.eps0, q.D0]
    pv[[_FH, _PH0, _XH]] = [q.f_h, q.p_h0, q.x_h]
    pv[[_KV1, _KV2, _TV1, _TV2]] = [q.k_v1, q.k_v2, q.tau_v1, q.tau_v2]
    pv[[_PM, _PMAX, _PS, _TAUP, _KAPPA, _R0, _VD, _A0]] = [
        q.p_m, q.p_max, q.p_supply, q.tau_p, q.kappa, q.R0, q.V_dead, q.A0]
    pv[[_I, _BD, _TC, _WC, _G, _PHIG]] = [q.total_inertia, q.damping, q.tau_c, q.omega_c, q.gravity_torque, q.phi_g]
    pv[[_PHIS, _KS, _DS, _HH]] = [q.phi_stop, q.k_stop, q.d_stop, q.h]
    return pv


_NOISE_BLOCK = 1024


class PneumaticArmTwin:
    """Simulated pneumatic arm implementing the :class:`anodec.Rig` protocol.

    Parameters
    ----------
    setup : {1, 2}
        Setup 1: horizontal, no load. Setup 2: vertical, 0.6 kg at 0.25 m.
    seed : int
        Seeds the per-seed sensor offset, the sensor noise and (if
        ``randomize``) the parameter draw, via ``numpy.random.SeedSequence``.
    params : TwinParams, optional
        Full parameter set (overrides ``setup``'s nominal one).
    randomize : bool
        Draw +-10 % on inertia, damping, f_h, k_v; +-5 % on the force scale
        (inside [1, 1.26]); +-20 % on tau_p (spec section 6).
    disturbances : sequence of Disturbance, optional
        External torques, timed from each ``reset()``.
    precondition_time : float
        Seconds of ``u = u_max`` in ``reset()`` (3 s, paper Sec. III-A).
    first_trial : int
        Noise-stream index of the first ``reset()`` (later resets count up),
        so that a trial can be rerun alone with the noise it had in a series.

    Attributes
    ----------
    dt, u_min, u_max, phi_min, phi_max : float
        The Rig attributes (0.01 s, -6/6 bar, -1/1 rad).
    params : TwinParams
    param_hash : str
    last_pressures : tuple of float
        Muscle pressures ``(p1, p2)`` in bar at the last sample.
    t : float
        Time since ``reset()`` returned (s).

    Notes
    -----
    Determinism: ``SeedSequence(seed).spawn(3)`` gives the parameter, sensor and
    spare streams; the noise of the ``n``-th ``reset()`` (counted from 0) comes
    from the sensor stream's ``n``-th spawned child, so trial ``n`` is the same
    whatever ran before, and every ``reset()`` restarts from one canonical rest
    state (phi = 0, p = p_m, no hysteresis or creep memory) before the
    preconditioning.
    """

    dt: float = 0.01
    u_min: float = -6.0
    u_max: float = 6.0
    phi_min: float = -1.0
    phi_max: float = 1.0

    def __init__(
        self,
        setup: int = 1,
        seed: int = 0,
        *,
        params: TwinParams | None = None,
        randomize: bool = False,
        disturbances: Sequence[Disturbance] | None = None,
        precondition_time: float = 3.0,
        first_trial: int = 0,
    ) -> None:
        if setup not in (1, 2):
            raise ValueError(f"setup must be 1 or 2, got {setup!r}")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.setup = int(setup)
        self.seed = int(seed)
        ss = np.random.SeedSequence(self.seed)
        self._ss_params, self._ss_sensor, _ = ss.spawn(3)
        q = params if params is not None else setup_params(setup)
        if randomize:
            g = np.random.default_rng(self._ss_params)
            q = dataclasses.replace(
                q,
                inertia=q.inertia * g.uniform(0.9, 1.1),
                damping=q.damping * g.uniform(0.9, 1.1),
                f_h=q.f_h * g.uniform(0.9, 1.1),
                k_v1=q.k_v1 * g.uniform(0.9, 1.1),
                k_v2=q.k_v2 * g.uniform(0.9, 1.1),
                force_scale=float(np.clip(q.force_scale * g.uniform(0.95, 1.05), 1.0, 1.26)),
                tau_p=q.tau_p * g.uniform(0.8, 1.2),
            )
        self.randomize = bool(randomize)
        self.params = q
        self.param_hash = q.hash()
        self._pv = _pack(q)
        self._nsub = int(round(self.dt / q.h))
        if abs(self._nsub * q.h - self.dt) > 1e-12:
            raise ValueError(f"dt={self.dt} must be a multiple of params.h={q.h}")
        lat = int(round(q.sensor_latency / q.h))
        if not 0 <= lat < self._nsub:
            raise ValueError(f"sensor_latency must be in [0, {self.dt}) s, got {q.sensor_latency}")
        self._meas_sub = self._nsub - 1 - lat
        self._ndelay = int(round(q.delay / q.h))
        self._quant = 2.0 * math.pi / 2 ** int(q.sensor_bits)
        self._noise_std = math.radians(q.sensor_noise_deg)
        off_rng = np.random.default_rng(self._ss_sensor.spawn(1)[0])
        self.sensor_offset = math.radians(q.sensor_offset_deg) * off_rng.uniform(-1.0, 1.0)
        if precondition_time < 0:
            raise ValueError(f"precondition_time must be >= 0 s, got {precondition_time!r}")
        self.precondition_time = float(precondition_time)
        self._dist_rows = np.zeros((0, 6))
        self.set_disturbances(disturbances or [])
        if int(first_trial) != first_trial or first_trial < 0:
            raise ValueError(f"first_trial must be a non-negative integer, got {first_trial!r}")
        self._n_resets = int(first_trial)
        self._ready = False
        self.last_pressures: tuple[float, float] = (q.p_m, q.p_m)
        self._phi1 = np.zeros(1)
        self._p1 = np.zeros((1, 2))
        self._u1 = np.zeros(1)

    # -- configuration -------------------------------------------------------
    def set_disturbances(self, disturbances: Iterable[Disturbance]) -> None:
        """Set the external torques applied after each subsequent ``reset()``.

        Parameters
        ----------
        disturbances : iterable of Disturbance
        """
        disturbances = list(disturbances)
        rows = []
        for i, d in enumerate(disturbances):
            if not isinstance(d, Disturbance):
                raise TypeError(f"disturbances[{i}] must be a Disturbance, got {type(d).__name__}")
            rows.append(d.as_row())
        self.disturbances = disturbances
        self._dist_rows = np.asarray(rows, float).reshape(-1, 6)
        self._dist = self._dist_rows.copy()

    def meta(self) -> dict:
        """Metadata for a :class:`anodec.data.Recording` made on this twin."""
        return {
            "source": "twin",
            "setup": self.setup,
            "seed": self.seed,
            "param_hash": self.param_hash,
            "randomize": self.randomize,
            "twin_params": self.params.to_dict(),
            "sensor_offset_rad": self.sensor_offset,
            "precondition_s": self.precondition_time,
        }

    # -- Rig protocol ----------------------------------------------------------
    def _fresh_state(self) -> None:
        q = self.params
        self._x = np.zeros(_NSTATE)
        self._x[2] = self._x[3] = q.p_m
        self._slip = np.zeros((2, int(q.n_slip)))
        self._xi = np.empty((2, 2))
        self._xi[0, :] = q.eps0 * q.L0
        self._xi[1, :] = q.eps0 * q.L0
        self._ubuf = np.zeros(self._ndelay)
        self._dist = self._dist_rows.copy()

    def _advance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = u.shape[0]
        phi = np.empty(n)
        p = np.empty((n, 2))
        _run(self._x, self._slip, self._xi, self._ubuf, self._pv, self._dist, u, self._nsub, self._meas_sub, phi, p)
        return phi, p

    def _measure(self, phi_true: np.ndarray) -> np.ndarray:
        n = phi_true.shape[0]
        noise = np.empty(n)
        filled = 0
        while filled < n:
            if self._noise_pos >= _NOISE_BLOCK:
                self._noise = self._noise_rng.standard_normal(_NOISE_BLOCK)
                self._noise_pos = 0
            take = min(n - filled, _NOISE_BLOCK - self._noise_pos)
            noise[filled : filled + take] = self._noise[self._noise_pos : self._noise_pos + take]
            self._noise_pos += take
            filled += take
        y = phi_true + self.sensor_offset + self._noise_std * noise
        return np.round(y / self._quant) * self._quant

    def reset(self, precondition: bool = True, *, trial: int | None = None) -> float:
        """Restart from rest, hold ``u = u_max`` for ``precondition_time`` s, return the first angle.

        Parameters
        ----------
        precondition : bool
            If False, start at rest at phi = 0 with the pressures at ``p_m``
            (the spec prototype's start; not the paper's).
        trial : int, optional
            Index of the noise stream; default: the number of earlier resets.

        Returns
        -------
        float
            Measured angle ``phi_0`` (rad).
        """
        n = self._n_resets if trial is None else int(trial)
        if n < 0:
            raise ValueError(f"trial must be >= 0, got {trial!r}")
        self._n_resets = n + 1
        self._noise_rng = np.random.default_rng(np.random.SeedSequence(self._ss_sensor.entropy,
                                                                      spawn_key=self._ss_sensor.spawn_key + (1, n)))
        self._noise = np.empty(0)
        self._noise_pos = _NOISE_BLOCK
        self._fresh_state()
        n_pre = int(round(self.precondition_time / self.dt)) if precondition else 0
        self._x[4] = -n_pre * self.dt
        if n_pre:
            u = np.full(n_pre, self.u_max)
            if self._ndelay:
                self._ubuf[:] = 0.0
            phi, p = self._advance(u)
            phi0 = phi[-1]
            self.last_pressures = (float(p[-1, 0]), float(p[-1, 1]))
        else:
            phi0 = self._x[0]
            self.last_pressures = (float(self._x[2]), float(self._x[3]))
        self._x[4] = 0.0
        self._ready = True
        return float(self._measure(np.array([phi0]))[0])

    def step(self, u: float) -> float:
        """Apply ``u`` (bar, clipped to ``[u_min, u_max]``) for one period; return the measured angle.

        Parameters
        ----------
        u : float
            Difference pressure command (bar). NaN or inf is rejected (ValueError, nothing applied).

        Returns
        -------
        float
            Measured angle (rad) at the end of the period.
        """
        if not self._ready:
            raise RuntimeError("PneumaticArmTwin.step() called before reset()")
        u = finite_command(u, "PneumaticArmTwin")
        self._u1[0] = min(max(u, self.u_min), self.u_max)
        _run(self._x, self._slip, self._xi, self._ubuf, self._pv, self._dist, self._u1, self._nsub,
             self._meas_sub, self._phi1, self._p1)
        self.last_pressures = (float(self._p1[0, 0]), float(self._p1[0, 1]))
        return float(self._measure(self._phi1)[0])

    @property
    def t(self) -> float:
        """Time since ``reset()`` returned, in seconds."""
        return float(self._x[4]) if self._ready else 0.0

    @property
    def true_angle(self) -> float:
        """The simulated (noise-free, unquantised) joint angle now (rad)."""
        return float(self._x[0])

    # -- batch -------------------------------------------------------------------
    def simulate_open_loop(
        self, u: np.ndarray, *, precondition: bool = True, return_pressures: bool = False,
        trial: int | None = None, measured: bool = True,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Reset, then apply the whole input sequence in one compiled call.

        Bit-identical to ``phi0 = reset(); [step(u_k) for u_k in u]`` with the same trial index.

        Parameters
        ----------
        u : array_like, shape (N,)
            Inputs (bar); clipped to ``[u_min, u_max]``.
        precondition : bool
            As in :meth:`reset`.
        return_pressures : bool
            Also return the pressures ``(N + 1, 2)``.
        trial : int, optional
            Noise stream index, as in :meth:`reset`.
        measured : bool
            If False return the true angle (no sensor model).

        Returns
        -------
        phi : numpy.ndarray, shape (N + 1,)
            ``phi_0 ... phi_N`` (rad).
        p : numpy.ndarray, shape (N + 1, 2), optional
        """
        u = np.asarray(u, float)
        if u.ndim != 1:
            raise ValueError(f"u must be 1-D, got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError("u contains NaN or inf")
        u = np.clip(u, self.u_min, self.u_max)
        phi0_meas = self.reset(precondition=precondition, trial=trial)
        phi0_true = self._x[0]
        p0 = self.last_pressures
        phi, p = self._advance(np.ascontiguousarray(u))
        self.last_pressures = (float(p[-1, 0]), float(p[-1, 1])) if len(u) else p0
        if measured:
            out = np.concatenate([[phi0_meas], self._measure(phi)])
        else:
            out = np.concatenate([[phi0_true], phi])
        if return_pressures:
            return out, np.vstack([np.asarray(p0)[None, :], p])
        return out


def param_table_markdown(params: TwinParams | None = None) -> str:
    """A Markdown table of every parameter: name, value, unit, source, meaning."""
    q = params or TwinParams()
    lines = ["| parameter | value | unit | source | meaning |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(q):
        lines.append(f"| `{f.name}` | {getattr(q, f.name):g} | {f.metadata['unit']} | {f.metadata['source']} | "
                     f"{f.metadata['doc']} |")
    return "\n".join(lines)


def static_angle(u: float, params: TwinParams | None = None) -> float:
    """Equilibrium angle of the static force map alone (no hysteresis, creep, gravity) at command ``u``."""
    from scipy.optimize import brentq

    q = params or TwinParams()
    p1 = min(max(q.p_m + u / 2, 0.0), q.p_max)
    p2 = min(max(q.p_m - u / 2, 0.0), q.p_max)

    def tau(phi: float) -> float:
        e = q.r * phi / q.L0
        return float(q.r * (sarosi_force(p1, q.eps0 + e, q) - sarosi_force(p2, q.eps0 - e, q)))

    return float(brentq(tau, -1.5, 1.5))  # pyright: ignore[reportArgumentType]
