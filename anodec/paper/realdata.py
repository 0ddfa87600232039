"""Real measured data: the antagonistic-PAM joint recording ``e2_5050`` of pneu-sim.

Source: https://github.com/jonreal/pneu-sim, ``data/data.mat`` at commit
06c6b0ce8efb5319a317ee15328e883829ddde9e (Apache-2.0), the data behind Wang &
Realmuto, "Physics-Embedded Neural ODEs for Learning Antagonistic Pneumatic
Artificial Muscle Dynamics", arXiv:2602.23670. ``data/real/README.md`` has the
full provenance and the license notice.

SISO framing (the source README's suggestion ``F -> x``): the input is the
joint motor command of the test bench, the output the joint angle. The
1 kHz record (28.03 s, already low-pass filtered at 3 Hz, zero-phase, by the
authors) is decimated to 100 Hz with ``x[::10]``.

Stored columns of ``data/real/pam_e2_5050.csv`` (a :mod:`anodec.data` recording):

``t``   s, ``k / 100``.
``u``   the motor command ``F r`` (dimensionless, peaks at exactly +-1; ``F = u / r``
        is the "scaled force input" of data.mat, +-145.45, in N if the command is a
        torque in N m). Normalised to [-1, 1], so no arbitrary scale is baked in.
``phi`` joint angle in rad, ``x / r`` with the pulley radius ``r = 0.006875 m``.
``p1``, ``p2``  flexor / extensor muscle pressures, bar gauge (outputs, not inputs).

:func:`load_real_pam` cuts the record into equal windows (see there) and
scales ``u`` by ``u_scale`` (default 6, so the input spans the paper's
``[-6, 6]`` bar range: the paper's model has no input normalisation).

``python -m anodec.paper.realdata --out data/real`` regenerates the files from the
shared ``data.mat`` (needs ``scipy``); tests only read the committed CSV.
"""

from __future__ import annotations

import os
import pathlib
from typing import Sequence

import numpy as np

from ..data import Recording, load_recording, save_recording
from ..pipeline import ProbingData
from . import paths

__all__ = [
    "PULLEY_RADIUS",
    "REAL_DATA_DIR",
    "REAL_STEM",
    "SOURCE_MAT",
    "convert_pam_mat",
    "load_real_pam_recording",
    "load_real_pam",
]

#: pulley radius of the pneu-sim bench (m): angle = x / r, command = F r
PULLEY_RADIUS = 0.006875
REAL_STEM = "pam_e2_5050"
# REAL_DATA_DIR (the committed recording, ``<root>/data/real``) and SOURCE_MAT (the shared original,
# only needed to regenerate) are resolved when read (:mod:`anodec.paper.paths`), not at import.
REAL_DATA_DIR: pathlib.Path
SOURCE_MAT: pathlib.Path


def __getattr__(name: str) -> pathlib.Path:
    if name == "REAL_DATA_DIR":
        return paths.data_dir() / "real"
    if name == "SOURCE_MAT":
        return paths.repo_root().parent / "shared" / "data" / "pneu-sim-pam" / "data.mat"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

_DECIMATE = 10
_FS_RAW = 1000.0


def convert_pam_mat(mat_path: str | os.PathLike | None = None, out: str | os.PathLike | None = None) -> pathlib.Path:
    """Convert pneu-sim ``data.mat`` (e2_5050) into ``<out>/pam_e2_5050.csv`` + ``.json``.

    Parameters
    ----------
    mat_path : path-like
        The original MATLAB v5 file (variables ``F``, ``x``, ``dx``, ``p1``, ``p2``, each (28027, 1)).
    out : path-like
        Output folder (created if missing).

    Returns
    -------
    pathlib.Path
        The CSV path.

    Raises
    ------
    FileNotFoundError
        If ``mat_path`` does not exist.
    ValueError
        If a variable is missing or the shapes disagree.
    """
    from scipy.io import loadmat

    mat_path = pathlib.Path(mat_path if mat_path is not None else __getattr__("SOURCE_MAT"))
    if not mat_path.is_file():
        raise FileNotFoundError(f"{mat_path}: pneu-sim data.mat not found (see data/real/README.md for the source)")
    d = loadmat(mat_path)
    missing = [k for k in ("F", "x", "p1", "p2") if k not in d]
    if missing:
        raise ValueError(f"{mat_path}: variable(s) {missing} missing; expected F, x, dx, p1, p2")
    raw = {k: np.asarray(d[k], float).ravel() for k in ("F", "x", "p1", "p2")}
    n_raw = raw["F"].size
    if any(v.size != n_raw for v in raw.values()):
        raise ValueError(f"{mat_path}: variables have different lengths {[v.size for v in raw.values()]}")
    sel = slice(0, None, _DECIMATE)
    u = raw["F"][sel] * PULLEY_RADIUS
    u = np.clip(u, -1.0, 1.0)  # removes float noise only: F r peaks at exactly +-1
    phi = raw["x"][sel] / PULLEY_RADIUS
    n = u.size
    rec = Recording.new(
        {"t": np.arange(n) / (_FS_RAW / _DECIMATE), "u": u, "phi": phi,
         "p1": raw["p1"][sel] / 100.0, "p2": raw["p2"][sel] / 100.0},
        setup=0, source="rig", kind="trial", sample_rate_hz=_FS_RAW / _DECIMATE,
        u_min=-1.0, u_max=1.0, phi_min=-0.2, phi_max=0.2, start_time="2025-01-16T00:00:00Z",
        units={"u": "1 (motor command F*r, +-1 = F +-145.45)", "phi": "rad", "p1": "bar", "p2": "bar"},
        plant="pneu-sim antagonistic PAM joint, experiment e2_5050 (co-contraction 50/50, ~366 kPa)",
        origin="https://github.com/jonreal/pneu-sim/blob/06c6b0ce8efb5319a317ee15328e883829ddde9e/data/data.mat",
        license="Apache-2.0",
        processing=("data.mat as released (theta low-passed 3 Hz zero-phase by the authors, x = theta r); "
                    "decimated 1 kHz -> 100 Hz by x[::10]; u = F r; phi = x / r; p = kPa / 100"),
        pulley_radius_m=PULLEY_RADIUS,
        note="start_time is the source commit date; the recording date is not published",
    )
    out = pathlib.Path(out if out is not None else __getattr__("REAL_DATA_DIR"))
    out.mkdir(parents=True, exist_ok=True)
    return save_recording(out / REAL_STEM, rec, overwrite=True)


def load_real_pam_recording(root: str | os.PathLike | None = None) -> Recording:
    """The committed 100 Hz recording (validated by :func:`anodec.data.load_recording`)."""
    return load_recording(pathlib.Path(root if root is not None else paths.data_dir() / "real") / REAL_STEM)


def load_real_pam(
    root: str | os.PathLike | None = None,
    *,
    window: float = 5.0,
    stride: float = 5.0,
    n_val: int = 1,
    u_scale: float = 6.0,
) -> ProbingData:
    """Train/validation windows of the real PAM recording, as ANODEC probing data.

    The record is one 28 s run of a slow clipped sinusoid (period 9.93 s,
    zero crossings at 4.50, 9.46, 14.43, 19.39, 24.36 s), so it is cut by
    cycles: window ``i`` covers ``[i * stride, i * stride + window)``. The
    default 5 s windows at a 5 s stride are half-cycles (half period 4.965 s),
    so every window starts at the same phase of the input (0.7 s after an
    input zero crossing, alternately on the rising and the falling side) and
    in nearly the same state (angle 0.2-1.5 deg). That matters: the paper's
    model always starts from ``xi(0) = 0``, which suits trials that all start
    in one state (the paper presaturates the arm before each trial). The
    record holds five such windows: four for training (0-20 s) and the fifth,
    later one for validation (20-25 s), the paper's 5+1 structure less one
    training trial; the last 3 s are unused. Windows whose start drifts
    through the cycle fit badly: six 4.6 s windows (a literal 5+1) reach
    1.7 deg validation RMSE, worse than a static linear map, against 0.3 deg
    here (1500 steps, lr 1e-2).

    Parameters
    ----------
    root : path-like
        Folder of ``pam_e2_5050.csv`` / ``.json``.
    window, stride : float
        Window length and start spacing (s).
    n_val : int
        Number of final windows kept for validation.
    u_scale : float
        Multiplies the normalised command (+-1); 6 maps it onto the paper's +-6 bar range.

    Returns
    -------
    ProbingData
        ``u`` (scaled command), ``phi`` (rad), ``dt = 0.01``,
        ``u_min/u_max = -/+u_scale``, ``phi_min/phi_max`` the measured angle range.

    Raises
    ------
    ValueError
        If fewer than ``n_val + 1`` windows fit in the record.
    """
    if not window > 0 or not stride > 0:
        raise ValueError(f"window and stride must be > 0 s, got window={window!r}, stride={stride!r}")
    if not u_scale > 0:
        raise ValueError(f"u_scale must be > 0, got {u_scale!r}")
    rec = load_real_pam_recording(root)
    dt = 1.0 / float(rec.meta["sample_rate_hz"])
    n = int(round(window / dt))
    starts: list[int] = []
    while True:
        s = int(round(len(starts) * stride / dt))
        if s + n > rec.n_samples:
            break
        starts.append(s)
    if len(starts) < n_val + 1:
        raise ValueError(f"only {len(starts)} window(s) of {window} s at stride {stride} s fit in the "
                         f"{rec.n_samples * dt:.2f} s record; need n_val + 1 = {n_val + 1}")
    u = np.stack([rec.u[s : s + n] for s in starts]) * float(u_scale)
    phi = np.stack([rec.phi[s : s + n] for s in starts])
    return ProbingData(u=u, phi=phi, dt=dt, u_min=-float(u_scale), u_max=float(u_scale),
                       phi_min=float(phi.min()), phi_max=float(phi.max()), n_val=int(n_val))


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: convert the shared data.mat into data/real/pam_e2_5050.csv + .json."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m anodec.paper.realdata", description=main.__doc__)
    ap.add_argument("--mat", default=None, help="path of pneu-sim data.mat (default: shared/data/pneu-sim-pam/data.mat beside the checkout)")
    ap.add_argument("--out", default=None, help="output folder (default: data/real of the checkout)")
    args = ap.parse_args(argv)
    path = convert_pam_mat(args.mat, args.out)
    print(f"wrote {path} ({path.stat().st_size} bytes) and {path.with_suffix('.json').name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
