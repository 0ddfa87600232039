"""The reproduction pipeline behind the notebooks: data, cached training, evaluation, Table I.

(About 700 lines, one job: the functions the notebooks call, one group per notebook; splitting it per notebook
would spread the shared training cache and the evaluation protocol over several modules.)

Every notebook in ``notebooks/`` is a thin layer over these functions, so a
second notebook (or a script) gets the same numbers. Trained weights are cached
under ``cache/`` with a JSON sidecar, keyed by a hash of the training
configuration and the data; a matching cache entry is loaded with
``torch.load(weights_only=True)`` instead of retraining.

Quick mode (the notebooks' papermill parameter ``quick``, or the environment variable ``ANODEC_QUICK=1``, used by CI and nbval)
cuts the step counts and writes figures and recordings under ``build/quick/``
so that the committed ``figures/`` are never overwritten by a quick run.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from .. import checkpoint
from .._version import __version__
from ..controllers import NeuralODEController
from ..data import Recording, save_recording
from ..integration import simulate_model
from ..metrics import mean_std
from ..models import NeuralODEModel
from ..pipeline import ProbingData, Trial, evaluate, probe
from ..plants.model_rig import ModelRig
from ..plants.twin import Disturbance, PneumaticArmTwin
from ..signals import probing_inputs
from ..training import FitResult, fit_controller, fit_model
from . import paths
from .artefacts import ARTEFACTS, artefact, artefact_path
from .datasets import load_probing, load_references, probing_recordings
from .setups import (
    EVAL_TRIAL_BASE,
    FAMILY_NAMES,
    N_PROBING_TRIALS,
    PAPER,
    PAPER_TABLE1,
    PROBE_SEED,
    REFERENCE_FAMILIES,
    SETUP_NAMES,
    SETUPS,
    SIM_EPOCH,
    TRIAL_DURATION,
    TWIN_SEED,
    baseline_pid,
    check_setup,
)

__all__ = [
    "QUICK_MODEL_STEPS",
    "QUICK_CONTROLLER_STEPS",
    "TrainConfig",
    "notebook_setup",
    "use_quick",
    "training_estimate_s",
    "quick_mode",
    "quick_steps",
    "figures_dir",
    "results_dir",
    "twin",
    "probing_data",
    "learn_model",
    "learn_controller",
    "evaluate_references",
    "reference_trial",
    "disturbance_trials",
    "table1",
    "table1_markdown",
    "headline",
    "write_json",
    "record_probing",
    "predict",
    "wide_rmse",
    "run_evaluation",
    "recovery_errors",
    "model_closed_loop_check",
    "robust_recipe",
    "robust_design",
    "robust_ensemble",
    "run_robust_evaluation",
    "feedforward_recipe",
    "feedforward_design",
    "run_feedforward_evaluation",
    # the paper's constants, defined in anodec.paper.setups (re-exported for the notebooks)
    "SETUPS",
    "SETUP_NAMES",
    "FAMILY_NAMES",
    "REFERENCE_FAMILIES",
    "TRIAL_DURATION",
    "PAPER_TABLE1",
    "PAPER",
    "ARTEFACTS",
    "artefact",
    "artefact_path",
    "baseline_pid",
]

QUICK_MODEL_STEPS = 300
QUICK_CONTROLLER_STEPS = 60
def quick_mode() -> bool:
    """True when ``ANODEC_QUICK`` is set to a non-empty value other than ``0``."""
    return os.environ.get("ANODEC_QUICK", "") not in ("", "0")


def quick_steps(model_steps: int, controller_steps: int) -> tuple[int, int]:
    """The step counts to use: cut to the quick values in quick mode, unchanged otherwise."""
    if quick_mode():
        return min(model_steps, QUICK_MODEL_STEPS), min(controller_steps, QUICK_CONTROLLER_STEPS)
    return model_steps, controller_steps


def use_quick(quick: bool = False) -> bool:
    """Switch quick mode on for this process if ``quick`` (the notebooks' papermill parameter); return :func:`quick_mode`.

    ``quick=False`` leaves ``ANODEC_QUICK`` as it is, so the environment variable still works as a fallback.
    """
    if quick:
        os.environ["ANODEC_QUICK"] = "1"
    return quick_mode()


def notebook_setup(
    setup: int, seed: int = 0, model_steps: int = 50_000, controller_steps: int = 12_000, *, quick: bool = False
) -> tuple[TrainConfig, Path]:
    """The preamble of the notebooks: quick mode (:func:`use_quick`), step counts, the training configuration, the figures folder.

    Returns
    -------
    config : TrainConfig
        For ``setup`` and ``seed``, with the step counts cut in quick mode (:func:`quick_steps`).
    figures : pathlib.Path
        :func:`figures_dir`.
    """
    use_quick(quick)
    model_steps, controller_steps = quick_steps(model_steps, controller_steps)
    config = TrainConfig(setup=check_setup(setup), seed=seed, model_steps=model_steps, controller_steps=controller_steps)
    return config, figures_dir()


def figures_dir() -> Path:
    """``figures/``, or ``build/quick/figures`` in quick mode."""
    path = paths.build_dir() / "quick" / "figures" if quick_mode() else paths.figures_dir()
    path.mkdir(parents=True, exist_ok=True)
    return path


def results_dir(setup: int) -> Path:
    """Where evaluation recordings go: ``build/results/setup<N>`` (``build/quick/...`` in quick mode)."""
    base = paths.build_dir() / "quick" if quick_mode() else paths.build_dir()
    path = base / "results" / f"setup{setup}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def twin(setup: int, *, first_trial: int = 0, disturbances=None) -> PneumaticArmTwin:
    """The digital twin of ``setup`` that produced the committed data (seed ``TWIN_SEED``)."""
    return PneumaticArmTwin(check_setup(setup), seed=TWIN_SEED, first_trial=first_trial, disturbances=disturbances)


def probing_data(setup: int, data_dir: str | Path | None = None) -> ProbingData:
    """The six committed probing trials of ``setup`` as a :class:`~anodec.ProbingData`."""
    return _from_recordings(setup, load_probing(check_setup(setup), Path(data_dir) if data_dir else paths.data_dir()))


def _from_recordings(setup: int, recs: list[Recording]) -> ProbingData:
    # Round to the CSV's digits, so freshly recorded trials equal the committed files exactly.
    return ProbingData.from_recordings(recs, twin(setup))


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (the cache key, with the data hash)."""

    setup: int
    seed: int = 0
    model_steps: int = 50_000
    controller_steps: int = 12_000
    lr: float = 1e-3
    backend: str = "fast"
    dtype: str = "float32"
    model_hold: str = "zoh"
    controller_hold: str = "zoh"
    same_sample: bool = True
    controller_batch_size: int = 6
    controller_minibatches: int = 5
    loss: str = "squared"

    @classmethod
    def of(cls, recipe, setup: int, **changes) -> "TrainConfig":
        """The configuration of ``recipe`` (a :class:`~anodec.recipes.PaperRecipe`) for ``setup``, with ``changes``."""
        from ..recipes.paper import holds

        model_hold, controller_hold = holds(recipe.hold)
        fields = dict(setup=setup, model_steps=recipe.model_steps, controller_steps=recipe.controller_steps,
                      model_hold=model_hold, controller_hold=controller_hold, same_sample=recipe.same_sample,
                      controller_batch_size=recipe.controller_batch_size,
                      controller_minibatches=recipe.controller_minibatches, loss=recipe.loss)
        return cls(**{**fields, **changes})


#: the fields of :class:`TrainConfig` that the model does not depend on (left out of its cache key)
_CONTROLLER_ONLY = ("controller_steps", "controller_hold", "same_sample", "controller_batch_size", "controller_minibatches")


def _cache_paths(kind: str, key: dict) -> tuple[Path, str]:
    digest = checkpoint.config_hash(key)[:16]
    return paths.cache_dir() / f"setup{key['setup']}" / f"{kind}-{digest}", digest


def _save_history(path: Path, result: FitResult) -> None:
    h = result.history
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path.with_suffix(".history.npz"),
        train_loss=np.asarray(h["train_loss"]),
        val_step=np.asarray(h["val_step"]),
        val_loss=np.asarray(h["val_loss"]),
    )


def _load_history(path: Path, meta: dict) -> FitResult:
    with np.load(path.with_suffix(".history.npz"), allow_pickle=False) as z:
        train = z["train_loss"].tolist()
        history = {"step": list(range(len(train))), "train_loss": train, "val_step": z["val_step"].tolist(), "val_loss": z["val_loss"].tolist()}
    fit = meta["extra"]["fit"]
    return FitResult(history=history, best_step=fit["best_step"], best_val_loss=fit["best_val_loss"], stopped=fit["stopped"], elapsed_s=fit["elapsed_s"], steps_done=fit["steps_done"])


def _fit_meta(result: FitResult) -> dict:
    return {"best_step": result.best_step, "best_val_loss": result.best_val_loss, "stopped": result.stopped, "elapsed_s": result.elapsed_s, "steps_done": result.steps_done}


def _cached(path: Path) -> dict | None:
    if path.with_suffix(".pt").exists() and path.with_suffix(".json").exists() and path.with_suffix(".history.npz").exists():
        return checkpoint.read_sidecar(path)
    return None


_TIMING_NOTEBOOK = {"model": ("02_model_learning.ipynb", 50_000), "controller": ("03_controller_learning.ipynb", 12_000)}


def training_estimate_s(kind: str, setup: int, steps: int) -> float | None:
    """Seconds that training ``kind`` (``"model"`` / ``"controller"``) for ``steps`` took on the machine that made ``figures/``.

    Scaled from the committed ``figures/reproduce_timings.json`` (the notebook's time at paper scale, so an
    upper bound of the training alone); None if that file is missing.
    """
    try:
        timings = json.loads((paths.repo_root() / "figures" / artefact("timings")).read_text())
        notebook, paper_steps = _TIMING_NOTEBOOK[kind]
        return float(timings[f"setup{setup}"][notebook]) * steps / paper_steps
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _announce(kind: str, setup: int, steps: int) -> None:
    estimate = training_estimate_s(kind, setup, steps)
    when = f"about {estimate / 60:.1f} min on the machine that made figures/ (figures/{artefact('timings')})" if estimate is not None else "no time estimate"
    hint = "" if quick_mode() else " For a run of seconds: quick=True (papermill -p quick True) or ANODEC_QUICK=1."
    print(f"Not in the training cache: training the {kind} of Setup {setup} now, {steps:,} Adam steps ({'quick mode' if quick_mode() else 'paper scale'}); "
          f"{when}. A progress bar follows.{hint}", flush=True)


def _train_cached(key: dict, seed: int, data: ProbingData, train, force: bool) -> tuple[Any, FitResult, bool]:
    """Load the cache entry of ``key`` or run ``train()`` and store its result (only if it completed)."""
    path, _ = _cache_paths(key["kind"], key)
    meta = None if force else _cached(path)
    if meta is not None and meta.get("extra", {}).get("key") == key:
        return checkpoint.load(path), _load_history(path, meta), True
    _announce(key["kind"], key["setup"], key["model_steps"] if key["kind"] == "model" else key["controller_steps"])
    module, result = train()
    if result.stopped == "completed":
        _save_history(path, result)
        checkpoint.save(module, path, seed=seed, data_hash=data.fingerprint(), extra={"key": key, "fit": _fit_meta(result)}, overwrite=True)
    return module, result, False


def learn_model(config: TrainConfig, data: ProbingData | None = None, *, force: bool = False, progress: bool = True) -> tuple[NeuralODEModel, FitResult, bool]:
    """Fit the neural-ODE model of ``config.setup``, or load it from the cache.

    Parameters
    ----------
    config : TrainConfig
        Setup, seed, step counts, backend.
    data : ProbingData, optional
        Defaults to the committed probing data of the setup.
    force : bool
        Retrain even if the cache matches.
    progress : bool
        Show a progress bar.

    Returns
    -------
    model : NeuralODEModel
    result : FitResult
    cached : bool
        Whether the model came from the cache.
    """
    data = data if data is not None else probing_data(config.setup)
    key = {"kind": "model", **asdict(config), "data": data.fingerprint(), "anodec": __version__}
    for name in _CONTROLLER_ONLY:
        key.pop(name)
    (u_tr, y_tr), (u_va, y_va) = data.train, data.val

    def train():
        return fit_model(
            u_tr, y_tr, u_va, y_va, dt=data.dt, steps=config.model_steps, lr=config.lr, seed=config.seed,
            backend=config.backend, dtype=getattr(torch, config.dtype), progress=progress, hold=config.model_hold,
            loss=config.loss,
        )

    return _train_cached(key, config.seed, data, train, force)


def learn_controller(
    config: TrainConfig, model: NeuralODEModel, data: ProbingData | None = None, *, force: bool = False, progress: bool = True
) -> tuple[NeuralODEController, FitResult, bool]:
    """Train the controller of ``config.setup`` on the frozen ``model``, or load it from the cache.

    Parameters
    ----------
    config : TrainConfig
    model : NeuralODEModel
        The learned model (its parameters are part of the cache key).
    data : ProbingData, optional
        Gives the ranges and horizon; defaults to the committed data.
    force : bool
        Retrain even if the cache matches.
    progress : bool
        Show a progress bar.

    Returns
    -------
    controller : NeuralODEController
    result : FitResult
    cached : bool
    """
    data = data if data is not None else probing_data(config.setup)
    model_hash = checkpoint.config_hash({k: v.tolist() for k, v in model.state_dict().items()})
    key = {"kind": "controller", **asdict(config), "data": data.fingerprint(), "model": model_hash, "anodec": __version__}
    def train():
        return fit_controller(
            model, phi_min=data.phi_min, phi_max=data.phi_max, u_min=data.u_min, u_max=data.u_max,
            duration=data.duration, dt=data.dt, steps=config.controller_steps, lr=config.lr, seed=config.seed,
            backend=config.backend, progress=progress, hold=config.controller_hold, same_sample=config.same_sample,
            batch_size=config.controller_batch_size, minibatches=config.controller_minibatches, loss=config.loss,
        )

    return _train_cached(key, config.seed, data, train, force)


def evaluate_references(setup: int, controllers: dict, *, save_to: Path | None = None) -> tuple[pd.DataFrame, dict]:
    """Run every committed evaluation reference of ``setup`` with each controller on the twin.

    Each trial starts from the twin's saturated state; a reference and all
    controllers on it share one sensor-noise stream (a paired comparison).

    Parameters
    ----------
    setup : int
    controllers : dict
        Name (``"pid"``, ``"anodec"``, ...) to controller.
    save_to : pathlib.Path, optional
        Folder for one recording per trial (``<family>_<NN>_<name>``).

    Returns
    -------
    rmse : pandas.DataFrame
        Tidy: ``setup, references, index, controller, rmse_deg``.
    trials : dict
        ``(family, index, name) -> Trial``.
    """
    refs = load_references(check_setup(setup), paths.data_dir())
    rows, trials = [], {}
    trial_number = EVAL_TRIAL_BASE
    for family in (f.name for f in REFERENCE_FAMILIES[setup]):
        for index, reference in enumerate(refs[family]):
            for name, controller in controllers.items():
                rig = twin(setup, first_trial=trial_number)
                trial = evaluate(rig, controller, reference)
                trials[(family, index, name)] = trial
                rows.append({"setup": setup, "references": family, "index": index, "controller": name, "rmse_deg": trial.rmse_deg})
                if save_to is not None:
                    save_recording(Path(save_to) / f"{family}_{index:02d}_{name}", trial.to_recording(rig, source="twin", start_time=SIM_EPOCH, controller=name, reference_family=family, reference_index=index), overwrite=True)
            trial_number += 1
    return pd.DataFrame(rows), trials


def reference_trial(setup: int, family: str, index: int, controller) -> Trial:
    """One trial of :func:`evaluate_references`: ``controller`` on committed reference ``index`` of ``family``.

    The same reference, twin trial number (so the same sensor-noise stream) and start state as there, so
    the RMSE is the one ``rmse_setup<N>.csv`` records for that controller; a fraction of a second (the
    explorer notebook runs one per controller and selection).

    Raises
    ------
    ValueError
        An unknown ``setup``, a ``family`` not in :data:`REFERENCE_FAMILIES` of the setup, or an ``index``
        outside ``0 .. count - 1`` of the family.
    """
    families = REFERENCE_FAMILIES[check_setup(setup)]
    names = [f.name for f in families]
    if family not in names:
        raise ValueError(f"family {family!r}: Setup {setup} has the reference families {names}")
    position = names.index(family)
    count = families[position].count
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < count:
        raise ValueError(f"index {index!r}: Setup {setup} has {count} {family} references, 0 to {count - 1}")
    reference = load_references(setup, paths.data_dir())[family][index]
    first_trial = EVAL_TRIAL_BASE + sum(f.count for f in families[:position]) + int(index)
    return evaluate(twin(setup, first_trial=first_trial), controller, reference)


def disturbance_trials(setup: int, controller, reference_level: float = 0.0, *, duration: float | None = None) -> dict[str, tuple[Trial, list[Disturbance]]]:
    """The two disturbed trials of the paper's Fig. 6 on the twin.

    ``"pokes"``: two short pushes (+-1.5 N m for 0.1 s) at 30 % and 65 % of the
    trial. ``"grabs"``: four grab-and-hold disturbances of 0.3 s, each pulling
    the arm 0.2 rad away from the reference (alternating sides) with a stiff
    hand spring (40 N m/rad). The reference is constant at ``reference_level``.

    Parameters
    ----------
    setup : int
    controller : controller
    reference_level : float
        Constant reference angle (rad).
    duration : float, optional
        Trial length (s); default the setup's trial duration, the horizon the
        controller was trained for.

    Returns
    -------
    dict
        Name to ``(trial, disturbances)``.
    """
    T = float(duration if duration is not None else TRIAL_DURATION[check_setup(setup)])
    n = int(round(T / 0.01))
    scenarios = {
        "pokes": [Disturbance.poke(T * 0.3, torque=1.5), Disturbance.poke(T * 0.65, torque=-1.5)],
        "grabs": [
            Disturbance.grab(T * (0.1 + 0.22 * i), duration=0.3, position=reference_level + (0.2 if i % 2 == 0 else -0.2))
            for i in range(4)
        ],
    }
    out = {}
    for number, (name, dist) in enumerate(scenarios.items()):
        rig = twin(setup, first_trial=EVAL_TRIAL_BASE + 500 + number, disturbances=dist)
        out[name] = (evaluate(rig, controller, np.full(n, reference_level)), dist)
    return out


def table1(per_reference: pd.DataFrame) -> pd.DataFrame:
    """Aggregate per-reference RMSE into Table I (mean and std, ``ddof=0``).

    Parameters
    ----------
    per_reference : pandas.DataFrame
        Columns ``setup, references, index, pid_rmse, anodec_rmse``.

    Returns
    -------
    pandas.DataFrame
        ``setup, references, n, pid_mean, pid_std, anodec_mean, anodec_std``.
    """
    rows = []
    for (setup, family), group in per_reference.groupby(["setup", "references"], sort=False):  # pyright: ignore[reportGeneralTypeIssues]
        pid_mean, pid_std = mean_std(group["pid_rmse"])
        an_mean, an_std = mean_std(group["anodec_rmse"])
        rows.append({"setup": setup, "references": family, "n": len(group), "pid_mean": pid_mean, "pid_std": pid_std, "anodec_mean": an_mean, "anodec_std": an_std})
    return pd.DataFrame(rows)


def table1_markdown(ours: pd.DataFrame, paper: pd.DataFrame = PAPER_TABLE1) -> str:
    """Markdown of our Table I beside the paper's (RMSE in degrees, mean ± std)."""
    lines = [
        "| setup | references | N | PI (twin) | ANODEC (twin) | PI (paper) | ANODEC (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for _, row in ours.iterrows():
        match = paper[(paper.setup == row.setup) & (paper.references == row.references)]
        paper_cells = ["–", "–"]
        if len(match):
            p = match.iloc[0]
            paper_cells = [f"{p.pid_mean:.2f} ± {p.pid_std:.2f}", f"{p.anodec_mean:.2f} ± {p.anodec_std:.2f}"]
        lines.append(
            f"| {row.setup} | {FAMILY_NAMES.get(row.references, row.references)} | {row.n} | "
            f"{row.pid_mean:.2f} ± {row.pid_std:.2f} | {row.anodec_mean:.2f} ± {row.anodec_std:.2f} | "
            + " | ".join(paper_cells) + " |"
        )
    return "\n".join(lines) + "\n"


def headline(per_reference: pd.DataFrame) -> dict:
    """The paper's headline figures: mean RMSE reduction and how often ANODEC beats PI.

    The reduction is the mean over references of ``1 - anodec/pid`` (the
    paper's "on average 45.9 % lower RMSE across all reference signals"),
    per setup and over all references.
    """
    out = {}
    for label, group in [("all", per_reference), *[(f"setup{s}", g) for s, g in per_reference.groupby("setup")]]:
        reduction = 1.0 - group["anodec_rmse"] / group["pid_rmse"]
        out[label] = {
            "n": int(len(group)),
            "anodec_wins": int((group["anodec_rmse"] < group["pid_rmse"]).sum()),
            "mean_reduction_pct": float(100 * reduction.mean()),
            "mean_rmse_pid": float(group["pid_rmse"].mean()),
            "mean_rmse_anodec": float(group["anodec_rmse"].mean()),
        }
    return out


def write_json(path: Path, obj) -> None:
    """Write JSON with sorted keys and a trailing newline."""
    Path(path).write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")


def record_probing(setup: int, n_trials: int = N_PROBING_TRIALS) -> ProbingData:
    """Record probing trials of ``setup`` on the twin.

    With the paper's 6 trials this is exactly what ``data/`` holds. More
    trials (the paper's iterative probing, Sec. III-A) extend the same seeded
    input sequence: the last trial is still the validation trial.
    """
    if n_trials == N_PROBING_TRIALS:
        return _from_recordings(check_setup(setup), probing_recordings(setup))
    rig = twin(check_setup(setup))
    inputs = probing_inputs(n_trials, TRIAL_DURATION[setup], rig.dt, rig.u_min, rig.u_max, seed=PROBE_SEED[setup])
    return probe(rig, inputs)


def predict(model: NeuralODEModel, data: ProbingData, backend: str = "fast") -> np.ndarray:
    """Open-loop model prediction for every trial of ``data``, ``(n_trials, N)``."""
    with torch.no_grad():
        u = torch.as_tensor(data.u).to(model.A1.dtype)
        return simulate_model(model, u, dt=data.dt, backend=backend).double().numpy()


def wide_rmse(rmse: pd.DataFrame) -> pd.DataFrame:
    """Per-reference RMSE in wide form: ``setup, references, index, pid_rmse, anodec_rmse``."""
    wide = rmse.pivot_table(index=["setup", "references", "index"], columns="controller", values="rmse_deg", sort=False).reset_index()
    wide.columns.name = None
    return wide.rename(columns={"pid": "pid_rmse", "anodec": "anodec_rmse"})[["setup", "references", "index", "pid_rmse", "anodec_rmse"]]  # pyright: ignore[reportReturnType]


def run_evaluation(
    config: TrainConfig, data: ProbingData | None = None, *, force: bool = False, progress: bool = True, save: bool = True
) -> tuple[pd.DataFrame, dict]:
    """Learn (or load) model and controller for ``config`` and evaluate them and the PI on every reference.

    ``data`` defaults to the committed probing data. With ``save``, one
    recording per trial goes to :func:`results_dir`. Returns the wide
    per-reference table and the trials.
    """
    data = data if data is not None else probing_data(config.setup)
    model, _, _ = learn_model(config, data, force=force, progress=progress)
    controller, _, _ = learn_controller(config, model, data, force=force, progress=progress)
    save_to = results_dir(config.setup) if save else None
    rmse, trials = evaluate_references(config.setup, {"pid": baseline_pid(), "anodec": controller}, save_to=save_to)
    return wide_rmse(rmse), trials



def recovery_errors(runs: dict, window: float = 0.2) -> pd.DataFrame:
    """How far each disturbance pushed the arm, and how well the loop recovered before the next one.

    Parameters
    ----------
    runs : dict
        Output of :func:`disturbance_trials`.
    window : float
        Length (s) of the recovery window, which ends where the next
        disturbance starts (or the trial ends).

    Returns
    -------
    pandas.DataFrame
        ``trial, disturbance, t_start, peak_deviation_deg`` (largest error while
        disturbed) and ``error_after_deg`` (mean absolute error in the window).
    """
    rows = []
    for name, (trial, dist) in runs.items():
        error = np.degrees(np.abs(trial.phi - trial.reference))
        starts = [d.t_start for d in dist] + [trial.t[-1] + trial.t[1]]
        for i, d in enumerate(dist):
            during = (trial.t >= d.t_start) & (trial.t <= d.t_start + d.duration)
            after = (trial.t >= starts[i + 1] - window) & (trial.t < starts[i + 1])
            rows.append({
                "trial": name, "disturbance": i, "t_start": d.t_start,
                "peak_deviation_deg": float(error[during].max()),
                "error_after_deg": float(error[after].mean()),
            })
    return pd.DataFrame(rows)



def model_closed_loop_check(setup: int, model: NeuralODEModel, data: ProbingData, n_levels: int = 9) -> pd.DataFrame:
    """The PI baseline on the learned model and on the twin, for constant references.

    If the model is fit for control design, the PI behaves alike on both. A
    large gap means the model gets the closed loop wrong (for instance its
    steady state), and a controller trained on it inherits that.

    Returns
    -------
    pandas.DataFrame
        ``setup, reference, pid_rmse_model, pid_rmse_twin, final_model, final_twin`` (RMSE in degrees, angles in rad).
    """
    levels = np.linspace(data.phi_min, data.phi_max, n_levels)
    n = data.u.shape[1]
    # A learned model is not a sensor: a closed loop that drifts far outside the angle range
    # is this check's finding, not a fault to stop on, so the model rig gets a wide range
    # (the pipeline's range check still stops a model that blows up).
    span = data.phi_max - data.phi_min
    wide = (data.phi_min - 10.0 * span, data.phi_max + 10.0 * span)
    rows = []
    for level in levels:
        reference = np.full(n, level)
        on_model = evaluate(ModelRig(model, data.dt, data.u_min, data.u_max, *wide), baseline_pid(), reference)
        on_twin = evaluate(twin(setup, first_trial=EVAL_TRIAL_BASE + 900), baseline_pid(), reference)
        rows.append({"setup": setup, "reference": level, "pid_rmse_model": on_model.rmse_deg, "pid_rmse_twin": on_twin.rmse_deg,
                     "final_model": on_model.phi[-1], "final_twin": on_twin.phi[-1]})
    return pd.DataFrame(rows)


#: first twin trial number of the robust recipe's own rig trials (probing, tuning, loop: none shared with the paper's)
ROBUST_TRIAL_BASE = 5000


def robust_recipe():
    """The robust recipe of notebook 08: :data:`anodec.robust.ROBUST`, or a tiny one in quick mode."""
    from ..robust import ROBUST, RobustRecipe

    if quick_mode():
        return RobustRecipe(ensemble=2, n_trials=3, model_steps=40, refit_steps=10, controller_steps=10,
                            retrain_steps=5, batch_size=4, pool_size=16, loop_references=1)
    return ROBUST


def _robust_cache(setup: int, seed: int, recipe, kind: str = "robust") -> tuple[dict, Path]:
    """Cache key and path stem of a design of the twin with ``recipe`` (``kind``: ``"robust"`` or ``"feedforward"``)."""
    key = {"kind": kind, "setup": setup, "seed": int(seed), "recipe": asdict(recipe), "twin_seed": TWIN_SEED,
           "first_trial": ROBUST_TRIAL_BASE, "version": __version__}
    key = json.loads(json.dumps(key))  # as the sidecar stores it (tuples become lists), so a stored key compares equal
    return key, _cache_paths(kind, key)[0]


def robust_design(setup: int, seed: int = 0, *, force: bool = False, progress: bool = True,
                  recipe=None) -> tuple[Any, dict, bool]:
    """Design a controller for the twin of ``setup`` with ``design(rig, recipe="robust")``, cached under ``cache/``.

    The recipe probes and runs its loop trials on the twin itself (trial numbers from
    ``ROBUST_TRIAL_BASE``), with the setup's trial length. ``recipe``: a
    :class:`~anodec.robust.RobustRecipe` other than notebook 08's (:func:`robust_recipe`),
    cached under its own key.

    Returns
    -------
    controller : NeuralODEController or PID
        What the recipe chose (a PID when the tuned PI start won on the rig).
    config : dict
        ``DesignResult.config`` (rig time, rounds, chosen candidate ...).
    cached : bool
        Whether it came from the cache.
    """
    recipe = robust_recipe() if recipe is None else recipe
    return _cached_design("robust", setup, seed, recipe, recipe.ensemble, force=force, progress=progress)


def _cached_design(kind: str, setup: int, seed: int, recipe, ensemble: int, *, force: bool, progress: bool) -> tuple[Any, dict, bool]:
    """``design(twin, recipe=recipe)`` for :func:`robust_design` and :func:`feedforward_design`, cached under ``cache/``."""
    from .. import PID, design
    from .._io import atomic_write

    setup = check_setup(setup)
    key, path = _robust_cache(setup, seed, recipe, kind)
    sidecar = path.with_suffix(".design.json")
    if not force and sidecar.exists():
        meta = json.loads(sidecar.read_text())
        members = [path.with_name(f"{path.name}-model{k}.json") for k in range(ensemble)]
        if meta.get("key") == key and all(m.exists() for m in members):
            c = meta["controller"]
            controller = PID(**c["pid"]) if c["type"] == "pid" else checkpoint.load(path)
            return controller, meta["config"], True
    print(f"Not in the cache: designing Setup {setup} with the {kind} recipe now "
          f"({'quick mode' if quick_mode() else 'its default budget, a few minutes on one core'}).", flush=True)
    rig = twin(setup, first_trial=ROBUST_TRIAL_BASE)
    duration = float(TRIAL_DURATION[setup])
    result = design(rig, seed=int(seed), recipe=recipe, trial_duration=duration, progress=progress)
    controller = result.controller
    if isinstance(controller, PID):
        record = {"type": "pid", "pid": {"kp": controller.kp, "ki": controller.ki, "kd": controller.kd,
                                         "u_min": controller.u_min, "u_max": controller.u_max}}
    else:
        record = {"type": type(controller).__name__}
        checkpoint.save(controller, path, seed=int(seed), extra={"key": key}, dt=float(rig.dt), overwrite=True)
    for k, member in enumerate(result.ensemble):
        checkpoint.save(member, path.with_name(f"{path.name}-model{k}"), seed=int(seed), extra={"key": key}, dt=float(rig.dt),
                        overwrite=True)
    config = json.loads(json.dumps(result.config, default=float))
    atomic_write(sidecar, (json.dumps({"key": key, "controller": record, "config": config}, indent=1, sort_keys=True)
                           + "\n").encode())
    return controller, config, False


def robust_ensemble(setup: int, seed: int = 0) -> list[NeuralODEModel]:
    """The ensemble of models :func:`robust_design` fitted (from the cache; run that first)."""
    recipe = robust_recipe()
    _, path = _robust_cache(check_setup(setup), seed, recipe)
    return [checkpoint.load(path.with_name(f"{path.name}-model{k}")) for k in range(recipe.ensemble)]  # pyright: ignore[reportReturnType]


def run_robust_evaluation(setup: int, seed: int = 0, *, force: bool = False, progress: bool = True, recipe=None):
    """The robust recipe's controller and the PI (2, 30) on every committed reference of ``setup``.

    ``recipe``: as in :func:`robust_design`.

    Returns
    -------
    wide : pandas.DataFrame
        ``setup, references, index, pid_rmse, anodec_rmse`` (``anodec_rmse``: the robust recipe),
        the columns of ``figures/rmse_per_reference.csv``.
    trials : dict
        ``(family, index, name) -> Trial``.
    config : dict
        The design's ``config``.
    """
    controller, config, _ = robust_design(setup, seed, force=force, progress=progress, recipe=recipe)
    rmse, trials = evaluate_references(setup, {"pid": baseline_pid(), "anodec": controller})
    return wide_rmse(rmse), trials, config



def feedforward_recipe():
    """The recipe of notebook 09: :data:`anodec.recipes.FEEDFORWARD` on notebook 08's robust recipe (the preview
    controller), or a tiny one in quick mode."""
    from dataclasses import replace

    from ..recipes import FEEDFORWARD

    if quick_mode():
        return replace(FEEDFORWARD, base=robust_recipe(), preview=replace(FEEDFORWARD.preview, iterations=5), pool_size=8)
    return replace(FEEDFORWARD, base=robust_recipe())


def feedforward_design(setup: int, seed: int = 0, *, force: bool = False, progress: bool = True) -> tuple[Any, dict, bool]:
    """Design a controller for the twin of ``setup`` with :func:`feedforward_recipe`, cached under ``cache/``.

    As :func:`robust_design` (the same twin trials: its base design is notebook 08's), then the recipe's
    preview controller, kept if the rig says so. Returns ``(controller, config, cached)``: a
    :class:`~anodec.feedforward.PreviewPI` when the preview was kept, else what the base kept.
    """
    recipe = feedforward_recipe()
    return _cached_design("feedforward", setup, seed, recipe, recipe.base.ensemble, force=force, progress=progress)


def run_feedforward_evaluation(setup: int, seed: int = 0, *, force: bool = False, progress: bool = True):
    """The feedforward recipe's controller and the PI (2, 30) on every committed reference of ``setup``.

    Returns ``(wide, trials, config, controller)``: as :func:`run_robust_evaluation` (``anodec_rmse``: the
    feedforward recipe), and the controller.
    """
    controller, config, _ = feedforward_design(setup, seed, force=force, progress=progress)
    rmse, trials = evaluate_references(setup, {"pid": baseline_pid(), "anodec": controller})
    return wide_rmse(rmse), trials, config, controller
