"""Regenerate every file under ``data/``: probing trials and evaluation references.

``python -m anodec.paper.datasets --out data`` rewrites the folder bit for bit:

``data/setup{1,2}/probe_{00..05}.csv/.json``
    The six open-loop probing trials of the paper's Algorithm 1 (2 sinusoids
    at 1 and 2 Hz, 4 random cubic splines; ``probe_05`` is the validation
    trial), each started by ``reset()`` on ``PneumaticArmTwin(setup, seed=0)``
    (trial ``i`` uses the twin's noise stream ``i``). Columns ``t, u, phi, p1, p2``.
    Setup 1 trials last 5 s, Setup 2 trials 8 s (paper Sec. V-E), 100 Hz.
``data/setup{1,2}/ref_{step,double_step,spline}_{NN}.csv/.json``
    Evaluation references (columns ``t, reference``), as many as Table I:
    Setup 1 2/2/12, Setup 2 2/2/4, lasting one trial (5 s / 8 s). Definitions
    in :data:`REFERENCE_FAMILIES` and ``docs/twin.md``.

Every draw is seeded explicitly (no global RNG); ``start_time`` is a fixed
simulated epoch so the files do not depend on when they were made. The
inputs are rounded to the CSV's digits before they drive the twin, so the
recorded ``u`` is exactly what was applied.
"""

from __future__ import annotations

import argparse
import pathlib
from typing import Sequence

import numpy as np

from .. import signals
from ..data import Recording, load_recording, rounded, save_recording
from ..plants.twin import PneumaticArmTwin
from . import paths
from .setups import DT, N_PROBING_TRIALS, PROBE_SEED, REFERENCE_FAMILIES, SIM_EPOCH, TRIAL_DURATION, TWIN_SEED, RefFamily, check_setup

__all__ = [
    "probing_recording",
    "probing_recordings",
    "reference_signal",
    "reference_recording",
    "reference_recordings",
    "load_probing",
    "load_references",
    "generate",
    "main",
]

_FAMILY_ID = {"step": 1, "double_step": 2, "spline": 3}

def _family(setup: int, name: str) -> RefFamily:
    for fam in REFERENCE_FAMILIES[setup]:
        if fam.name == name:
            return fam
    raise ValueError(f"unknown reference family {name!r}; known: {[f.name for f in REFERENCE_FAMILIES[setup]]}")


def reference_signal(setup: int, family: str, index: int) -> np.ndarray:
    """Reference ``index`` of ``family`` for ``setup``, sampled on the trial's time grid.

    The draw uses ``numpy.random.default_rng([setup, family_id, index])``.

    Parameters
    ----------
    setup : {1, 2}
    family : {"step", "double_step", "spline"}
    index : int
        0-based, below the family's count.

    Returns
    -------
    numpy.ndarray
        ``N = T / dt`` reference angles (rad).
    """
    check_setup(setup)
    fam = _family(setup, family)
    if not 0 <= index < fam.count:
        raise ValueError(f"index must be in [0, {fam.count}) for setup {setup} {family}, got {index!r}")
    rng = np.random.default_rng([setup, _FAMILY_ID[family], index])
    t = signals.time_grid(TRIAL_DURATION[setup], DT)
    n = t.size
    first = fam.strata[index % len(fam.strata)] if fam.strata else fam.first
    if family == "step":
        ref = signals.step_reference(n, rng.uniform(*first))
    elif family == "double_step":
        a = rng.uniform(*first)
        b = rng.uniform(*fam.second)
        switch = int(round(rng.uniform(*fam.switch) * n))
        ref = signals.double_step_reference(n, a, b, min(max(switch, 1), n - 1))
    else:
        times, values = [0.0], [rng.uniform(*fam.first)]
        while times[-1] < t[-1]:
            times.append(times[-1] + rng.uniform(*fam.switch))
            values.append(rng.uniform(*fam.second))
        ref = signals.spline_reference(t, times, values)
    return rounded(np.clip(ref, *fam.clip), "reference")


def _twin(setup: int) -> PneumaticArmTwin:
    return PneumaticArmTwin(setup=setup, seed=TWIN_SEED)


def probing_recording(setup: int, index: int, twin=None) -> Recording:
    """Probing trial ``index`` (0-5; 5 is validation) of ``setup`` on the twin.

    Parameters
    ----------
    setup : {1, 2}
    index : int
    twin : PneumaticArmTwin, optional
        Default ``PneumaticArmTwin(setup, seed=TWIN_SEED)``.

    Returns
    -------
    Recording
        Columns ``t, u, phi, p1, p2``; ``phi[k]`` measured at ``t_k``, ``u[k]``
        applied on ``[t_k, t_{k+1})`` (the last one is not applied).
    """
    check_setup(setup)
    T = TRIAL_DURATION[setup]
    inputs = signals.probing_inputs(n_trials=N_PROBING_TRIALS, duration=T, dt=DT, seed=PROBE_SEED[setup])
    if not 0 <= index < inputs.shape[0]:
        raise ValueError(f"index must be in [0, {inputs.shape[0]}), got {index!r}")
    u = rounded(inputs[index], "u")
    tw = twin if twin is not None else _twin(setup)
    phi, p = tw.simulate_open_loop(u[:-1], trial=index, return_pressures=True)
    t = np.arange(u.size) * DT
    meta = tw.meta()
    meta.pop("twin_params")
    return Recording.new(
        {"t": t, "u": u, "phi": phi, "p1": p[:, 0], "p2": p[:, 1]},
        setup=setup, source="twin", seed=tw.seed, param_hash=tw.param_hash, kind="trial",
        sample_rate_hz=1.0 / DT, u_min=tw.u_min, u_max=tw.u_max, phi_min=tw.phi_min, phi_max=tw.phi_max,
        start_time=SIM_EPOCH, trial_index=index, role="validation" if index == inputs.shape[0] - 1 else "training",
        input_kind="sinusoid" if index < 2 else "spline", probe_seed=PROBE_SEED[setup], twin_trial_stream=index,
        **{k: v for k, v in meta.items() if k not in ("source", "setup", "seed", "param_hash")},
    )


def probing_recordings(setup: int) -> list[Recording]:
    """All six probing trials of ``setup`` (a fresh twin)."""
    tw = _twin(setup)
    return [probing_recording(setup, i, tw) for i in range(N_PROBING_TRIALS)]


def reference_recording(setup: int, family: str, index: int) -> Recording:
    """The evaluation reference as a ``kind="reference"`` recording (columns ``t, reference``)."""
    ref = reference_signal(setup, family, index)
    fam = _family(setup, family)
    return Recording.new(
        {"t": np.arange(ref.size) * DT, "reference": ref},
        setup=setup, source="reference", seed=None, param_hash=None, kind="reference",
        sample_rate_hz=1.0 / DT, start_time=SIM_EPOCH, family=family, index=index,
        rng_seed=[setup, _FAMILY_ID[family], index],
        definition={"first": list(fam.first), "strata": [list(s) for s in fam.strata] if fam.strata else None, "second": list(fam.second), "switch": list(fam.switch),
                    "clip": list(fam.clip)},
    )


def reference_recordings(setup: int) -> list[tuple[str, Recording]]:
    """``(file stem, recording)`` for every evaluation reference of ``setup``."""
    out = []
    for fam in REFERENCE_FAMILIES[setup]:
        for i in range(fam.count):
            out.append((f"ref_{fam.name}_{i:02d}", reference_recording(setup, fam.name, i)))
    return out


def load_probing(setup: int, root: str | pathlib.Path | None = None) -> list[Recording]:
    """The six committed probing trials of ``setup`` (the last is validation); ``root`` defaults to the repository's ``data/``."""
    root = paths.data_dir() if root is None else root
    return [load_recording(pathlib.Path(root) / f"setup{setup}" / f"probe_{i:02d}") for i in range(N_PROBING_TRIALS)]


def load_references(setup: int, root: str | pathlib.Path | None = None) -> dict[str, list[np.ndarray]]:
    """The committed evaluation references of ``setup`` by family: ``{"step": [...], ...}``; ``root`` defaults to ``data/``."""
    root = paths.data_dir() if root is None else root
    out: dict[str, list[np.ndarray]] = {}
    for fam in REFERENCE_FAMILIES[setup]:
        out[fam.name] = [  # pyright: ignore[reportArgumentType]
            load_recording(pathlib.Path(root) / f"setup{setup}" / f"ref_{fam.name}_{i:02d}").reference
            for i in range(fam.count)
        ]
    return out


def generate(out: str | pathlib.Path = "data", setups: Sequence[int] = (1, 2)) -> list[pathlib.Path]:
    """Write every probing trial and reference of ``setups`` under ``out``; return the CSV paths."""
    written = []
    for setup in setups:
        folder = pathlib.Path(out) / f"setup{setup}"
        folder.mkdir(parents=True, exist_ok=True)
        for i, rec in enumerate(probing_recordings(setup)):
            written.append(save_recording(folder / f"probe_{i:02d}", rec, overwrite=True))
        for stem, rec in reference_recordings(setup):
            written.append(save_recording(folder / stem, rec, overwrite=True))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m anodec.paper.datasets --out data``: regenerate the raw data."""
    ap = argparse.ArgumentParser(prog="python -m anodec.paper.datasets", description=__doc__.splitlines()[0])  # pyright: ignore[reportOptionalMemberAccess]
    ap.add_argument("--out", default="data", help="output folder (default: data)")
    ap.add_argument("--setup", type=int, action="append", choices=(1, 2), help="only this setup (repeatable)")
    args = ap.parse_args(argv)
    paths = generate(args.out, args.setup or (1, 2))
    total = sum(p.stat().st_size + p.with_suffix(".json").stat().st_size for p in paths)
    print(f"wrote {len(paths)} recordings ({total / 1024:.0f} KiB) under {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
