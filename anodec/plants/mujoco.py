"""A generic MuJoCo adapter: any MJCF model with one actuator and one hinge joint as a :class:`~anodec.rig.Rig`.

Needs the optional ``mujoco`` package (``pip install 'anodec[mujoco]'``).
The suite's own model, :data:`TENDON_ELBOW_XML`, is a muscle-driven elbow
(a muscle on a spatial tendon wrapping a pulley, against a joint spring and
gravity); see ``docs/plants.md``.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ._sim import finite_command

__all__ = ["MujocoRig", "TENDON_ELBOW_XML", "tendon_elbow"]

#: path of the suite's muscle-driven elbow model (package data)
TENDON_ELBOW_XML = str(resources.files("anodec.plants") / "models" / "tendon_elbow.xml")


def _import_mujoco() -> Any:  # the bindings are a compiled module without stubs
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("MujocoRig needs the optional 'mujoco' package: pip install 'anodec[mujoco]'") from exc
    return mujoco


class MujocoRig:
    """A MuJoCo model with one actuator and one hinge joint, as a sampled SISO plant.

    ``step(u)`` writes ``u`` (clipped) to the actuator's control, advances
    ``substeps = dt / model timestep`` physics steps and returns the hinge
    angle (plus optional seeded sensor noise). ``reset()`` restores the
    model's initial state, sets the joint to ``reset_angle`` (and every other
    ``qpos``/``qvel`` entry as the model defines them), zeroes velocities and
    actuator activations, and holds ``reset_u`` for ``precondition_s`` s.

    Parameters
    ----------
    model_xml_or_path : str or pathlib.Path
        MJCF text, or the path of an MJCF file.
    actuator : str
        Name of the actuator driven by ``u``.
    joint : str
        Name of the hinge joint whose angle is ``phi``.
    dt : float
        Control period (s), a multiple of the model's ``timestep``.
    u_min, u_max : float, optional
        Command range; default: the actuator's ``ctrlrange`` (required if the
        actuator has none).
    phi_min, phi_max : float, optional
        Angle range (rad); default: the joint's ``range`` (required if the
        joint is not limited).
    reset_angle : float
        Joint angle set by ``reset()`` (rad).
    reset_u : float, optional
        Command held during the preconditioning (default ``u_min``).
    precondition_s : float
        Time ``reset_u`` is held after the reset, before ``phi_0`` is read (s).
    noise_deg : float
        White sensor noise (deg, standard deviation).
    seed : int
        Noise seed; the ``n``-th ``reset()`` draws from ``SeedSequence(seed, spawn_key=(n,))``.

    Raises
    ------
    ValueError
        On an unknown actuator or joint name, a joint that is not a hinge, a
        ``dt`` that is not a multiple of the timestep, or a missing range.
    ImportError
        Without the ``mujoco`` package.
    """

    def __init__(
        self,
        model_xml_or_path: str | Path,
        *,
        actuator: str | None = None,
        joint: str | None = None,
        dt: float = 0.01,
        u_min: float | None = None,
        u_max: float | None = None,
        phi_min: float | None = None,
        phi_max: float | None = None,
        reset_angle: float = 0.0,
        reset_u: float | None = None,
        precondition_s: float = 0.0,
        noise_deg: float = 0.0,
        seed: int = 0,
    ) -> None:
        mujoco = _import_mujoco()
        self._mj = mujoco
        src = model_xml_or_path
        if isinstance(src, Path) or (isinstance(src, str) and "<mujoco" not in src):
            path = Path(src)
            if not path.is_file():
                raise ValueError(f"model_xml_or_path: no MJCF file at {str(path)!r} (and the string is not MJCF text)")
            self.model = mujoco.MjModel.from_xml_path(str(path))
        else:
            self.model = mujoco.MjModel.from_xml_string(str(src))
        m = self.model
        if actuator is None:  # the model's only actuator
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
            if len(names) != 1 or not names[0]:
                raise ValueError(f"actuator=None needs a model with exactly one named actuator; actuators: {names}")
            actuator = names[0]
        if joint is None:  # the model's only hinge joint
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt)
                     if int(m.jnt_type[i]) == int(mujoco.mjtJoint.mjJNT_HINGE)]
            if len(names) != 1 or not names[0]:
                raise ValueError(f"joint=None needs a model with exactly one named hinge joint; hinge joints: {names}")
            joint = names[0]
        self.actuator_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator)
        if self.actuator_id < 0:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
            raise ValueError(f"actuator {actuator!r} not in the model; actuators: {names}")
        self.joint_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
        if self.joint_id < 0:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt)]
            raise ValueError(f"joint {joint!r} not in the model; joints: {names}")
        if int(m.jnt_type[self.joint_id]) != int(mujoco.mjtJoint.mjJNT_HINGE):
            raise ValueError(f"joint {joint!r} must be a hinge joint")
        self._qadr = int(m.jnt_qposadr[self.joint_id])
        self._vadr = int(m.jnt_dofadr[self.joint_id])
        ts = float(m.opt.timestep)
        self.dt = float(dt)
        self.substeps = int(round(self.dt / ts))
        if self.substeps < 1 or abs(self.substeps * ts - self.dt) > 1e-9 * max(1.0, self.dt):
            raise ValueError(f"dt={dt!r} must be a positive multiple of the model timestep {ts!r} s")
        if u_min is None or u_max is None:
            if not bool(m.actuator_ctrllimited[self.actuator_id]):
                raise ValueError(f"actuator {actuator!r} has no ctrlrange; give u_min and u_max")
            lo, hi = (float(v) for v in m.actuator_ctrlrange[self.actuator_id])
            u_min = lo if u_min is None else u_min
            u_max = hi if u_max is None else u_max
        if phi_min is None or phi_max is None:
            if not bool(m.jnt_limited[self.joint_id]):
                raise ValueError(f"joint {joint!r} has no range; give phi_min and phi_max")
            lo, hi = (float(v) for v in m.jnt_range[self.joint_id])
            phi_min = lo if phi_min is None else phi_min
            phi_max = hi if phi_max is None else phi_max
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.phi_min, self.phi_max = float(phi_min), float(phi_max)
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min must be < u_max, got {self.u_min!r}, {self.u_max!r}")
        if not self.phi_min < self.phi_max:
            raise ValueError(f"phi_min must be < phi_max, got {self.phi_min!r}, {self.phi_max!r}")
        self.reset_angle = float(reset_angle)
        self.reset_u = self.u_min if reset_u is None else float(reset_u)
        if not (math.isfinite(precondition_s) and precondition_s >= 0):
            raise ValueError(f"precondition_s must be a finite number >= 0, got {precondition_s!r}")
        self.precondition_s = float(precondition_s)
        if not (math.isfinite(noise_deg) and noise_deg >= 0):
            raise ValueError(f"noise_deg must be a finite number >= 0, got {noise_deg!r}")
        self.noise_std = math.radians(noise_deg)
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.data = mujoco.MjData(m)
        self._n_resets = 0
        self._ready = False

    def _measure(self) -> float:
        phi = float(self.data.qpos[self._qadr])
        if not math.isfinite(phi):
            raise FloatingPointError(f"MuJoCo simulation returned a non-finite joint angle ({phi!r})")
        if self.noise_std:
            phi += self.noise_std * float(self._rng.standard_normal())
        return phi

    def _hold(self, u: float, n_steps: int) -> None:
        self.data.ctrl[self.actuator_id] = u
        if n_steps > 0:
            self._mj.mj_step(self.model, self.data, nstep=n_steps)

    def reset(self) -> float:
        """Restore the initial state at ``reset_angle``, precondition, return the first angle (rad)."""
        mj, m, d = self._mj, self.model, self.data
        n = self._n_resets
        self._n_resets += 1
        self._rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(n,)))
        mj.mj_resetData(m, d)
        d.qpos[self._qadr] = self.reset_angle
        d.qvel[:] = 0.0
        if m.na:
            d.act[:] = 0.0
        d.ctrl[:] = 0.0
        d.ctrl[self.actuator_id] = self.reset_u
        mj.mj_forward(m, d)
        n_pre = int(round(self.precondition_s / float(m.opt.timestep)))
        self._hold(self.reset_u, n_pre)
        self._ready = True
        return self._measure()

    def step(self, u: float) -> float:
        """Hold ``u`` (clipped) for one period (``substeps`` physics steps); return the angle (rad)."""
        if not self._ready:
            raise RuntimeError("MujocoRig.step() called before reset()")
        u = finite_command(u, "MujocoRig")
        self._hold(min(max(u, self.u_min), self.u_max), self.substeps)
        return self._measure()

    @property
    def true_angle(self) -> float:
        """The joint angle without sensor noise (rad)."""
        return float(self.data.qpos[self._qadr])


def tendon_elbow(seed: int = 0, *, noise_deg: float = 0.1) -> MujocoRig:
    """The suite's muscle-driven elbow (:data:`TENDON_ELBOW_XML`) as a rig at 100 Hz.

    Command: muscle excitation in ``[0, 1]``; angle range the joint's
    ``[-0.2, 1.7]`` rad; ``reset()`` starts at 0 rad with the muscle relaxed
    and holds ``u = 0`` for 0.5 s.

    Parameters
    ----------
    seed : int
        Sensor-noise seed.
    noise_deg : float
        Sensor noise (deg).

    Returns
    -------
    MujocoRig
    """
    return MujocoRig(TENDON_ELBOW_XML, actuator="flexor", joint="elbow", dt=0.01, reset_angle=0.0, reset_u=0.0,
                     precondition_s=0.5, noise_deg=noise_deg, seed=seed)
