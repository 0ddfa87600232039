"""Take a trained controller to an embedded board or to control tools.

:func:`export` writes

``anodec_controller.json``
    Weights (continuous ``A1, b1, A2, b2`` and the folded discrete
    ``M, N, a2, b2``), ``dt``, the ranges, the hyperparameters and provenance
    (seed, data hash, package version).
``anodec_controller.h`` / ``anodec_controller.c``
    Dependency-free C99 (only ``<math.h>``'s ``tanh``)::

        typedef struct { double xi[ANODEC_NX]; } anodec_controller_state;
        void anodec_controller_reset(anodec_controller_state *s);
        double anodec_controller_step(anodec_controller_state *s, double phi, double reference);

    with exactly the semantics of
    :meth:`anodec.controllers.NeuralControllerRuntime.step`: return
    ``u_k = clamp(u_min + (u_max - u_min) (tanh(a2 xi_k + b2) / 2 + 1/2))``,
    then ``xi_{k+1} = M xi_k + N [phi_k, ref_k, 1]`` (plus, for a controller
    with anti-windup, ``n_aw * anti_windup * (tanh(v_k) - v_k)``,
    ``v_k = a2 xi_k + b2``, or ``n_aw * anti_windup * (clip(v_k, -c, c) - v_k)``
    with ``anti_windup_zone = c > 0``). Constants are printed
    with ``%.17g``, so a double build reproduces the Python runtime to
    rounding.

A :class:`~anodec.controllers.PID` (the tuned PI start a recipe may keep) is exported too: its gains
in the JSON, and a C99 PID behind the same two functions (its state struct holds the integral, the
filtered derivative and the last angle), with the semantics of
:class:`~anodec.controllers.PIDRuntime` (``anodec._export_pid``). A
:class:`~anodec.feedforward.FeedforwardPI` is exported as its PI plus the feedforward plans made here for
the references the board will track (``references=``), with ``anodec_controller_set_plan``; a
:class:`~anodec.feedforward.PreviewPI` as its PI and window weights, with ``anodec_controller_step_preview``.

:func:`to_statespace` gives the controller's linear part as a discrete
``control.StateSpace`` (optional dependency ``python-control``, extra
``anodec[control]``) plus its static output map.

The command ``python -m anodec.export CHECKPOINT --out DIR`` exports a
checkpoint written by :func:`anodec.checkpoint.save` (:func:`main`).

ONNX is not offered: the controller is five multiply-adds and a ``tanh`` per
step, and the C file is the portable form of it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ._export_pid import pid_c_sources, pid_json_dict
from ._io import atomic_write
from .controllers import PID, NeuralControllerRuntime, NeuralODEController
from .errors import ExportError

__all__ = ["export", "folded_controller", "FoldedController", "OutputMap", "to_statespace", "c_sources", "main", "FORMATS", "ExportError"]

#: file formats :func:`export` writes
FORMATS = ("json", "c")
_FILES = {"json": ("anodec_controller.json",), "c": ("anodec_controller.h", "anodec_controller.c")}
_JSON_FORMAT = "anodec-controller"
_JSON_VERSION = 1


@dataclass(frozen=True)
class FoldedController:
    """The deployed, sampled controller: ``u = out(a2 xi + b2)``, ``xi <- M xi + N [phi, ref, 1]``.

    Attributes
    ----------
    M : numpy.ndarray
        ``(nx, nx)`` state transition of one period.
    N : numpy.ndarray
        ``(nx, 3)`` input matrix for ``[phi, reference, 1]``.
    a2 : numpy.ndarray
        ``(nx,)`` output weights.
    b2 : float
        Output bias.
    u_min, u_max : float
        Output range.
    dt : float
        Sample period (s).
    anti_windup : float
        Back-calculation gain (0: none, the paper's class).
    n_aw : numpy.ndarray or None
        ``(nx,)`` input column of the held term ``anti_windup (tanh(v) - v)``
        (None without anti-windup).
    anti_windup_zone : float
        0: that term; ``c > 0``: ``anti_windup (clip(v, -c, c) - v)`` instead.
    d : numpy.ndarray or None
        ``(2,)`` direct feedthrough of ``[phi, reference]`` into ``v`` (None without it).
    """

    M: np.ndarray
    N: np.ndarray
    a2: np.ndarray
    b2: float
    u_min: float
    u_max: float
    dt: float
    anti_windup: float = 0.0
    n_aw: np.ndarray | None = None
    d: np.ndarray | None = None
    anti_windup_zone: float = 0.0

    @property
    def nx(self) -> int:
        """Controller state dimension."""
        return int(self.M.shape[0])


def _check_dt(dt) -> float:
    if dt is None:
        raise ExportError(
            "export needs the sample period dt (s) the controller will run at; the folded RK4 matrices depend on it. "
            "Pass dt=... (CLI: --dt), or save the checkpoint with its dt"
        )
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not math.isfinite(dt) or dt <= 0:
        raise ExportError(f"dt must be a finite number of seconds > 0, got {dt!r}")
    return float(dt)


def folded_controller(controller: NeuralODEController, dt: float | None) -> FoldedController:
    """Fold ``controller`` for period ``dt`` exactly as :class:`~anodec.controllers.NeuralControllerRuntime` does.

    Parameters
    ----------
    controller : NeuralODEController
        The trained controller.
    dt : float
        Sample period (s).

    Returns
    -------
    FoldedController

    Raises
    ------
    ExportError
        If ``dt`` is missing or invalid, or a matrix is not finite.
    """
    dt = _check_dt(dt)
    if not isinstance(controller, NeuralODEController):
        raise ExportError(f"can export a NeuralODEController or a PID, got {type(controller).__name__}")
    rt = NeuralControllerRuntime(controller, dt)
    aw = float(rt.anti_windup)
    folded = FoldedController(rt.M.copy(), rt.N[:, :3].copy(), rt.a2.copy(), float(rt.b2), float(rt.u_min),
                              float(rt.u_max), dt, aw, rt.N[:, 3].copy() if aw else None,
                              None if rt.d is None else rt.d.copy(), float(rt.anti_windup_zone) if aw else 0.0)
    for name in ("M", "N", "a2", "b2") + (("n_aw",) if aw else ()) + (("d",) if rt.d is not None else ()):
        if not np.all(np.isfinite(getattr(folded, name))):
            raise ExportError(f"controller matrix {name} is not finite at dt={dt}; refusing to export it")
    return folded


# ---------------------------------------------------------------------------
# JSON


def _json_dict(controller: NeuralODEController, folded: FoldedController, ranges: Mapping, provenance: Mapping) -> dict:
    def arr(t) -> Any:
        return np.asarray(t.detach().double().numpy() if hasattr(t, "detach") else t, float).tolist()

    discrete: dict[str, Any] = {
        "nx": folded.nx,
        "inputs": ["phi", "reference", "1"],
        "M": folded.M.tolist(),
        "N": folded.N.tolist(),
        "a2": folded.a2.tolist(),
        "b2": folded.b2,
        "step": "u = min(max(u_min + (u_max - u_min) * (0.5 * tanh(a2 . xi + b2) + 0.5), u_min), u_max); "
                "then xi = M xi + N [phi, reference, 1]; xi = 0 at reset",
    }
    if folded.d is not None:
        discrete["d"] = folded.d.tolist()
        discrete["step"] = discrete["step"].replace("a2 . xi + b2", "a2 . xi + d . [phi, reference] + b2")
    if folded.n_aw is not None:
        discrete["anti_windup"] = folded.anti_windup
        discrete["n_aw"] = folded.n_aw.tolist()
        sat = "min(max(v, -anti_windup_zone), anti_windup_zone)" if folded.anti_windup_zone else "tanh(v)"
        discrete["step"] = ("v = a2 . xi + b2; u = min(max(u_min + (u_max - u_min) * (0.5 * tanh(v) + 0.5), u_min), u_max); "
                            f"then xi = M xi + N [phi, reference, 1] + n_aw * anti_windup * ({sat} - v); xi = 0 at reset")
        if folded.anti_windup_zone:
            discrete["anti_windup_zone"] = folded.anti_windup_zone
        if folded.d is not None:
            discrete["step"] = discrete["step"].replace("v = a2 . xi + b2", "v = a2 . xi + d . [phi, reference] + b2")
    return {
        "format": _JSON_FORMAT,
        "format_version": _JSON_VERSION,
        "class": type(controller).__name__,
        "dt": folded.dt,
        "ranges": dict(ranges),
        "hyperparameters": controller.hyperparameters(),
        "weights": {"A1": arr(controller.A1), "b1": arr(controller.b1), "A2": arr(controller.A2), "b2": arr(controller.b2)},
        "discrete": discrete,
        "provenance": dict(provenance),
    }


# ---------------------------------------------------------------------------
# C99


def _g(x: float) -> str:
    s = f"{float(x):.17g}"
    if not any(c in s for c in ".en"):  # keep it a double literal
        s += ".0"
    return s


def _c_matrix(a: np.ndarray, indent: str = "    ") -> str:
    rows = [indent + "{" + ", ".join(_g(v) for v in row) + "}" for row in np.atleast_2d(a)]
    return "{\n" + ",\n".join(rows) + "\n}"


def c_sources(folded: FoldedController, ranges: Mapping, provenance: Mapping) -> tuple[str, str]:
    """Header and source of the C99 controller (see the module docstring).

    Parameters
    ----------
    folded : FoldedController
    ranges : mapping
        ``u_min``, ``u_max`` and, where known, ``phi_min``, ``phi_max``.
    provenance : mapping
        Written as a comment.

    Returns
    -------
    header, source : str
    """
    prov = "; ".join(f"{k}={v}" for k, v in provenance.items() if v is not None) or "none recorded"
    range_macros = "".join(
        f"#define ANODEC_{key.upper()} {_g(ranges[key])}\n" for key in ("phi_min", "phi_max") if ranges.get(key) is not None
    )
    header = f"""/* ANODEC neural-ODE controller, generated by anodec.export. C99, no dependencies but <math.h>.
 * Provenance: {prov}.
 *
 * Call anodec_controller_reset() at the start of a trial, then every ANODEC_DT seconds
 * u = anodec_controller_step(&s, phi, reference) with the angle measured now; apply u until
 * the next call. u lies in [ANODEC_U_MIN, ANODEC_U_MAX]. A NaN phi or reference gives a NaN u:
 * check your measurements (isfinite) and stop safely before calling.
 */
#ifndef ANODEC_CONTROLLER_H
#define ANODEC_CONTROLLER_H

#ifdef __cplusplus
extern "C" {{
#endif

#define ANODEC_NX {folded.nx}
#define ANODEC_DT {_g(folded.dt)}
#define ANODEC_U_MIN {_g(folded.u_min)}
#define ANODEC_U_MAX {_g(folded.u_max)}
{range_macros}
typedef struct {{ double xi[ANODEC_NX]; }} anodec_controller_state;

void anodec_controller_reset(anodec_controller_state *s);
double anodec_controller_step(anodec_controller_state *s, double phi, double reference);

#ifdef __cplusplus
}}
#endif

#endif /* ANODEC_CONTROLLER_H */
"""
    ft_decl, ft_z = "", ""
    if folded.d is not None:  # direct feedthrough: u_k sees phi_k and reference_k
        ft_decl = f"static const double anodec_d[2] = {{{_g(folded.d[0])}, {_g(folded.d[1])}}};\n"
        ft_z = "    z += anodec_d[0] * phi + anodec_d[1] * reference;\n"
    if folded.n_aw is None:
        aw_decl, aw_next = "", ""
        aw_out = "    u = (ANODEC_U_MAX - ANODEC_U_MIN) * (0.5 * tanh(z + anodec_b2) + 0.5) + ANODEC_U_MIN;"
    else:  # back-calculation anti-windup: a held input anti_windup (sat(v) - v) into the state
        zone = folded.anti_windup_zone  # 0: sat = tanh; > 0: the leak-free clip to +-ANODEC_AW_ZONE
        sat_doc = "clip(v_k, -ANODEC_AW_ZONE, ANODEC_AW_ZONE)" if zone else "tanh(v_k)"
        sat = "(v > ANODEC_AW_ZONE ? ANODEC_AW_ZONE : (v < -ANODEC_AW_ZONE ? -ANODEC_AW_ZONE : v))" if zone else "t"
        aw_decl = (f"/* anti-windup: xi_{{k+1}} += n_aw * ANODEC_AW * ({sat_doc} - v_k), v_k = a2 xi_k + b2 */\n"
                   f"#define ANODEC_AW {_g(folded.anti_windup)}\n"
                   + (f"#define ANODEC_AW_ZONE {_g(zone)}\n" if zone else "")
                   + f"static const double anodec_n_aw[ANODEC_NX] = {{{', '.join(_g(v) for v in folded.n_aw)}}};\n")
        aw_out = (f"    v = z + anodec_b2;\n    t = tanh(v);\n    w = ANODEC_AW * ({sat} - v);\n"
                  "    u = (ANODEC_U_MAX - ANODEC_U_MIN) * (0.5 * t + 0.5) + ANODEC_U_MIN;")
        aw_next = " + anodec_n_aw[i] * w"
    source = f"""/* ANODEC neural-ODE controller, generated by anodec.export (see anodec_controller.h). */
#include <math.h>

#include "anodec_controller.h"

/* xi_{{k+1}} = M xi_k + N [phi_k, reference_k, 1]: one RK4 step of period ANODEC_DT, folded. */
static const double anodec_M[ANODEC_NX][ANODEC_NX] = {_c_matrix(folded.M)};
static const double anodec_N[ANODEC_NX][3] = {_c_matrix(folded.N)};
static const double anodec_a2[ANODEC_NX] = {{{", ".join(_g(v) for v in folded.a2)}}};
static const double anodec_b2 = {_g(folded.b2)};
{ft_decl}{aw_decl}
void anodec_controller_reset(anodec_controller_state *s)
{{
    int i;
    for (i = 0; i < ANODEC_NX; ++i) {{
        s->xi[i] = 0.0;
    }}
}}

double anodec_controller_step(anodec_controller_state *s, double phi, double reference)
{{
    double z = 0.0, u, next[ANODEC_NX]{", v, t, w" if folded.n_aw is not None else ""};
    int i, j;
    for (j = 0; j < ANODEC_NX; ++j) {{
        z += anodec_a2[j] * s->xi[j];
    }}
{ft_z}{aw_out}
    if (u < ANODEC_U_MIN) {{
        u = ANODEC_U_MIN;
    }}
    if (u > ANODEC_U_MAX) {{
        u = ANODEC_U_MAX;
    }}
    for (i = 0; i < ANODEC_NX; ++i) {{
        double acc = 0.0;
        for (j = 0; j < ANODEC_NX; ++j) {{
            acc += anodec_M[i][j] * s->xi[j];
        }}
        next[i] = acc + (anodec_N[i][0] * phi + anodec_N[i][1] * reference + anodec_N[i][2]){aw_next};
    }}
    for (i = 0; i < ANODEC_NX; ++i) {{
        s->xi[i] = next[i];
    }}
    return u;
}}
"""
    return header, source


# ---------------------------------------------------------------------------
# python-control


@dataclass(frozen=True)
class OutputMap:
    """Static map from the linear part's output ``z`` to the command: ``u = clamp(u_min + (u_max - u_min) (tanh(z) + 1) / 2)``."""

    u_min: float
    u_max: float

    def __call__(self, z):
        """Command(s) for the linear output(s) ``z``."""
        z = np.asarray(z, float)
        return np.clip((self.u_max - self.u_min) * (0.5 * np.tanh(z) + 0.5) + self.u_min, self.u_min, self.u_max)


def to_statespace(controller: NeuralODEController, *, dt: float):
    """The controller's linear part as a discrete ``control.StateSpace`` and its output map.

    ``xi_{k+1} = M xi_k + N [phi_k, ref_k, 1]``, ``z_k = a2 xi_k + b2 * 1``
    (inputs ``phi``, ``reference`` and the constant ``1``; output ``z``),
    then ``u_k = output_map(z_k)``. A controller with anti-windup has a fourth
    input ``aw``, to be fed back as ``anti_windup * (tanh(z_k) - z_k)``
    (``FoldedController.anti_windup``; ``anti_windup * (clip(z_k, -c, c) - z_k)`` with
    ``anti_windup_zone = c > 0``): the linear part then no longer is the whole controller.

    Parameters
    ----------
    controller : NeuralODEController
    dt : float
        Sample period (s).

    Returns
    -------
    sys : control.StateSpace
        Discrete time, ``sys.dt == dt``.
    output_map : OutputMap

    Raises
    ------
    ImportError
        If python-control is not installed (``pip install anodec[control]``).
    """
    folded = folded_controller(controller, dt)
    try:
        import control
    except ImportError:  # pragma: no cover - exercised without the extra
        raise ImportError("to_statespace needs python-control: pip install 'anodec[control]'") from None
    d = (0.0, 0.0) if folded.d is None else (float(folded.d[0]), float(folded.d[1]))
    B, D, inputs = folded.N, np.array([[d[0], d[1], folded.b2]]), ["phi", "reference", "one"]
    if folded.n_aw is not None:  # the anti-windup term enters as a fourth input, fed back from z
        B, D, inputs = np.column_stack([B, folded.n_aw]), np.array([[d[0], d[1], folded.b2, 0.0]]), inputs + ["aw"]
    sys_ = control.ss(folded.M, B, folded.a2[None, :], D, folded.dt, inputs=inputs, outputs=["z"],
                      states=[f"xi{i}" for i in range(folded.nx)], name="anodec_controller")
    return sys_, OutputMap(folded.u_min, folded.u_max)


# ---------------------------------------------------------------------------
# export


def _provenance(seed, data_hash, meta: Mapping | None) -> dict:
    from ._version import __version__

    prov: dict = {"anodec_version": __version__, "seed": seed, "data_hash": data_hash}
    for key in ("seed", "data_hash", "anodec_version"):
        if meta and prov.get(key) is None and meta.get(key) is not None:
            prov[key] = meta[key]
    if meta and meta.get("anodec_version") and meta["anodec_version"] != __version__:
        prov["trained_with_anodec_version"] = meta["anodec_version"]
        prov["anodec_version"] = __version__
    return prov


def _sources(controller, *, dt, ranges, seed, data_hash, meta: Mapping | None):
    """``(controller, dt, ranges, provenance)`` of an export, from its three sources in one place.

    Each field comes from the first that has it: the explicit argument, then a :class:`~anodec.DesignResult`
    (its dataset's ``dt``, angle range and fingerprint, its config's seed), then a checkpoint sidecar ``meta``
    (its ``dt``, ``ranges``, ``seed``, ``data_hash`` and the version that trained it).
    """
    from .pipeline import DesignResult

    meta = dict(meta or {})
    if isinstance(controller, DesignResult):
        ds = controller.dataset
        dt = ds.dt if dt is None else dt
        ranges = {"phi_min": ds.phi_min, "phi_max": ds.phi_max, **(ranges or {})}
        seed = controller.config.get("seed") if seed is None else seed
        data_hash = ds.fingerprint() if data_hash is None else data_hash
        controller = controller.controller
    if dt is None:
        dt = meta.get("dt", (meta.get("extra") or {}).get("dt"))
    if ranges is None and isinstance(meta.get("ranges"), Mapping):
        ranges = {k: v for k, v in meta["ranges"].items() if k in ("phi_min", "phi_max")}
    return controller, dt, ranges, _provenance(seed, data_hash, meta)


def _ranges(controller: NeuralODEController | PID, ranges: Mapping | None) -> dict:
    out = {"u_min": float(controller.u_min), "u_max": float(controller.u_max), "phi_min": None, "phi_max": None}
    for key, value in (ranges or {}).items():
        if key not in out:
            raise ExportError(f"unknown range {key!r}; expected some of {sorted(out)}")
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not math.isfinite(value):
            raise ExportError(f"range {key} must be a finite number, got {value!r}")
        out[key] = float(value)
    if (out["u_min"], out["u_max"]) != (controller.u_min, controller.u_max):
        raise ExportError(f"ranges u_min/u_max {out['u_min']}, {out['u_max']} differ from the controller's "
                          f"{controller.u_min}, {controller.u_max}; its output is bounded by construction")
    if out["phi_min"] is not None and out["phi_max"] is not None and not out["phi_min"] < out["phi_max"]:
        raise ExportError(f"need phi_min < phi_max, got {out['phi_min']}, {out['phi_max']}")
    return out


def _plans(controller, references: Mapping[str, Any] | None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{name: (reference, u_ff)}`` of a FeedforwardPI's export (every reference checked, then planned in one batch)."""
    if not references:
        raise ExportError("a FeedforwardPI's feedforward is planned per reference: pass references={name: reference} "
                          "(the trajectories the board will track, rad, one value per sample at its dt)")
    refs: dict[str, np.ndarray] = {}
    for name, ref in references.items():
        if not isinstance(name, str) or not name:
            raise ExportError(f"reference names must be non-empty strings, got {name!r}")
        r = np.asarray(ref, dtype=float)
        if r.ndim != 1 or r.size < 2 or not np.isfinite(r).all():
            raise ExportError(f"reference {name!r} must be a finite 1-D array of at least 2 samples, got shape {r.shape}")
        refs[name] = r
    controller.prepare(list(refs.values()))
    return {name: (r, np.asarray(controller.plan(r), dtype=float)) for name, r in refs.items()}


def export(
    controller,
    out_dir: str | Path,
    *,
    dt: float | None = None,
    formats: Sequence[str] = ("json", "c"),
    ranges: Mapping[str, float | None] | None = None,
    seed: int | None = None,
    data_hash: str | None = None,
    meta: Mapping | None = None,
    overwrite: bool = False,
    references: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Export a trained controller as JSON and/or dependency-free C99.

    Parameters
    ----------
    controller : NeuralODEController, PID, FeedforwardPI, PreviewPI or DesignResult
        What to export. A :class:`~anodec.feedforward.PreviewPI` is written as its PI and window weights,
        with ``anodec_controller_step_preview(&s, phi, window)`` in the C. A :class:`~anodec.controllers.PID` (the tuned PI a recipe may keep) is
        written as its gains and a C99 PID with the same entry points and the semantics of
        :class:`~anodec.controllers.PIDRuntime`. A :class:`~anodec.DesignResult` also supplies
        ``dt``, the ranges, the seed and the data hash (explicit arguments win).
    out_dir : str or pathlib.Path
        Folder for ``anodec_controller.json``, ``.h`` and ``.c``.
    dt : float
        Sample period (s) the controller will run at. Required: ``None``
        raises :class:`ExportError` (except for a ``DesignResult``).
    formats : sequence of {"json", "c"}
        What to write.
    ranges : mapping, optional
        ``phi_min``/``phi_max`` (and ``u_min``/``u_max``, which must equal
        the controller's) of the rig it was designed for.
    seed, data_hash : optional
        Provenance of the training run.
    meta : mapping, optional
        A checkpoint sidecar (:func:`anodec.checkpoint.read_sidecar`):
        ``seed``, ``data_hash``, ``anodec_version``, ``dt`` and ``ranges``
        are taken from it where not given.
    overwrite : bool
        Replace existing files; otherwise an existing file raises
        :class:`FileExistsError` before anything is written.
    references : mapping of str to array, optional
        Required for a :class:`~anodec.feedforward.FeedforwardPI`, refused otherwise: the trajectories
        the board will track (rad, one value per sample at ``dt``), by name. Their plans are made here,
        through the controller's models (the board has no models), and written with the PI: the JSON's
        ``plans``, and ``anodec_plan_<i>`` arrays in the C with ``anodec_controller_set_plan``.

    Returns
    -------
    dict of str to pathlib.Path
        ``{"json": ..., "h": ..., "c": ...}`` for what was written (mode 0644,
        each file atomically).

    Raises
    ------
    ExportError
        Missing or invalid ``dt``, unknown format, bad ranges or a
        non-finite controller.

    Warns
    -----
    anodec.loop.UnstableControllerWarning
        If the controller's linear part is unstable on its own (a pole of ``M``
        with ``|z| > 1``, see :func:`anodec.loop.check_stability`); it is exported all the same.
    """
    controller, dt, ranges, prov = _sources(controller, dt=dt, ranges=ranges, seed=seed, data_hash=data_hash, meta=meta)
    formats = tuple(formats)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown or not formats:
        raise ExportError(f"unknown export format(s) {unknown}; choose from {list(FORMATS)}")
    out_dir = Path(out_dir)
    files: dict[str, tuple[Path, bytes]] = {}
    from .feedforward import FeedforwardPI, PreviewPI

    if references is not None and not isinstance(controller, FeedforwardPI):
        raise ExportError(f"references= applies to a FeedforwardPI (its plans are made per reference), not a {type(controller).__name__}")
    if isinstance(controller, (FeedforwardPI, PreviewPI)):  # made for one period: dt, if given, must be it
        made = controller.dt if dt is None else _check_dt(dt)
        if not math.isclose(made, controller.dt, rel_tol=1e-9):
            raise ExportError(f"dt={made!r} s, but the {type(controller).__name__} is made for dt={controller.dt!r} s")
        rng = _ranges(controller.pid, ranges)
        kind: dict[str, Any] = ({"plans": _plans(controller, references)} if isinstance(controller, FeedforwardPI)
                                else {"preview": controller})
        doc = pid_json_dict(controller.pid, made, rng, prov, fmt=_JSON_FORMAT, version=_JSON_VERSION, **kind)
        header, source = pid_c_sources(controller.pid, made, rng, prov, _g, **kind)
    elif isinstance(controller, PID):  # e.g. the tuned PI start the robust recipe kept
        dt = _check_dt(dt)
        rng = _ranges(controller, ranges)
        doc = pid_json_dict(controller, dt, rng, prov, fmt=_JSON_FORMAT, version=_JSON_VERSION)
        header, source = pid_c_sources(controller, dt, rng, prov, _g)
    else:
        folded = folded_controller(controller, dt)
        from .loop import check_stability

        check_stability(controller, folded.dt, stacklevel=3)  # warns (UnstableControllerWarning) for |z| > 1; still exported
        rng = _ranges(controller, ranges)
        doc = _json_dict(controller, folded, rng, prov)
        header, source = c_sources(folded, rng, prov)
    if "json" in formats:
        files["json"] = (out_dir / _FILES["json"][0], (json.dumps(doc, indent=2) + "\n").encode())
    if "c" in formats:
        files["h"] = (out_dir / _FILES["c"][0], header.encode())
        files["c"] = (out_dir / _FILES["c"][1], source.encode())
    if not overwrite:
        existing = [str(p) for p, _ in files.values() if p.exists()]
        if existing:
            raise FileExistsError(f"{', '.join(existing)}: exist(s); pass overwrite=True (CLI: --overwrite) to replace")
    return {key: atomic_write(path, data, overwrite=overwrite) for key, (path, data) in files.items()}


# ---------------------------------------------------------------------------
# command line


def build_parser() -> argparse.ArgumentParser:
    """Parser of ``anodec export`` / ``python -m anodec.export``."""
    p = argparse.ArgumentParser(
        prog="anodec export",
        description="Export a trained controller checkpoint (controller.pt + controller.json) as JSON and C99.",
    )
    p.add_argument("checkpoint", help="controller checkpoint: the .pt file or its base name (sidecar .json beside it)")
    p.add_argument("--out", required=True, help="output folder for anodec_controller.json/.h/.c")
    p.add_argument("--dt", type=float, default=None,
                   help="sample period in s (default: the 'dt' recorded in the checkpoint's sidecar; required if it has none)")
    p.add_argument("--format", dest="formats", action="append", choices=FORMATS, default=None,
                   help="format to write; repeat for several (default: json and c)")
    p.add_argument("--phi-min", type=float, default=None, help="lower angle limit of the rig, recorded in the export (default: from the sidecar)")
    p.add_argument("--phi-max", type=float, default=None, help="upper angle limit of the rig, recorded in the export (default: from the sidecar)")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files (default: refuse)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``anodec export CHECKPOINT --out DIR``; returns the exit status (0 ok, 2 bad input)."""
    from . import checkpoint
    from .loop import UnstableControllerWarning

    args = build_parser().parse_args(argv)
    try:
        meta = checkpoint.read_sidecar(args.checkpoint)
        module = checkpoint.load(args.checkpoint)
        from .feedforward import PreviewPI

        if not isinstance(module, (NeuralODEController, PID, PreviewPI)):
            raise ExportError(f"{args.checkpoint}: holds a {type(module).__name__}; the command exports a NeuralODEController "
                              "or PID checkpoint (a FeedforwardPI's plans are made per reference: use anodec.export(controller, "
                              "out, references={name: reference}) from Python)")
        ranges = None
        if args.phi_min is not None or args.phi_max is not None:
            ranges = {k: v for k, v in (meta.get("ranges") or {}).items() if k in ("phi_min", "phi_max")}
            ranges.update({k: v for k, v in (("phi_min", args.phi_min), ("phi_max", args.phi_max)) if v is not None})
        with warnings.catch_warnings(record=True) as caught:  # the stability warning as one line of the command
            warnings.simplefilter("always", UnstableControllerWarning)
            paths = export(module, args.out, dt=args.dt, formats=args.formats or FORMATS, ranges=ranges, meta=meta, overwrite=args.overwrite)
        for w in caught:
            if issubclass(w.category, UnstableControllerWarning):
                print(f"anodec export: warning: {w.message}", file=sys.stderr)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    except (ExportError, checkpoint.CheckpointError, FileExistsError) as exc:
        print(f"anodec export: error: {exc}", file=sys.stderr)
        return 2
    for path in paths.values():
        print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
