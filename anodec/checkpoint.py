"""Save and load trained models and controllers: a ``state_dict`` plus a JSON sidecar.

``<name>.pt`` holds the tensors (loaded with ``torch.load(weights_only=True)``),
``<name>.json`` the class, its hyperparameters, the seed, a hash of the
training data, the package version and anything else passed as ``extra``.
A :class:`~anodec.controllers.PID` has no tensors: its checkpoint is the JSON
file alone (``"class": "PID"``, the gains as hyperparameters).
The files are written as one unit (:func:`anodec._io.write_unit`), the sidecar
last: a crash leaves either nothing new under the names or a complete pending
unit that the next :func:`save` of the name or :func:`recover` finishes.
Nothing is overwritten unless asked (``overwrite=True``); of two concurrent
saves of one name exactly one wins, the other raises :class:`FileExistsError`;
a name with dots is kept whole (``run.v2`` -> ``run.v2.pt``).
Loading checks everything, before it builds anything, and raises
:class:`CheckpointError` on any failure: a missing or mismatching
``weights_sha256``, an unreadable or oversized file, sidecar fields of the
wrong type, a ``latent_size`` over :data:`MAX_LATENT_SIZE` or not that of the
stored tensors, tensors whose names, shapes or dtypes do not fit the class,
non-finite weights or gains.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from ._io import folder_lock, read_json, settle_unit, write_unit
from ._version import __version__
from .controllers import PID, NeuralODEController
from .errors import CheckpointError
from .models import NeuralODEModel

if TYPE_CHECKING:
    from .feedforward import FeedforwardPI, PreviewPI

__all__ = ["save", "load", "recover", "read_sidecar", "config_hash", "CheckpointError", "MAX_LATENT_SIZE"]

_CLASSES = {"NeuralODEModel": NeuralODEModel, "NeuralODEController": NeuralODEController}
#: the kinds a checkpoint holds
_KINDS = sorted([*_CLASSES, "PID", "FeedforwardPI", "PreviewPI"])
#: largest ``latent_size`` a checkpoint may declare (the paper's are 5 and 9)
MAX_LATENT_SIZE = 1024
#: the PID fields a checkpoint stores (its ``tuning`` record is not kept)
_PID_FIELDS = tuple(f.name for f in dataclasses.fields(PID) if f.name != "tuning")


def _base(path) -> Path:
    """The checkpoint's base name: ``path`` without a ``.pt`` / ``.json`` suffix (other dots kept)."""
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".pt", ".json") else p


def _with(base: Path, suffix: str) -> Path:
    return base.with_name(base.name + suffix)


def _exists(p: Path) -> FileExistsError:
    return FileExistsError(f"{p}: exists; refusing to overwrite a checkpoint (choose another name, "
                           "or pass overwrite=True)")


def config_hash(config: dict) -> str:
    """SHA-256 of a JSON-serialisable configuration (keys sorted)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def save(module: NeuralODEModel | NeuralODEController | PID | FeedforwardPI | PreviewPI, path: str | os.PathLike, *, seed: int | None = None,
         data_hash: str | None = None, extra: dict | None = None, dt: float | None = None, ranges: dict | None = None,
         overwrite: bool = False) -> Path:
    """Save a model or controller to ``path.pt`` + ``path.json`` (a :class:`PID` to ``path.json`` alone).

    A :class:`~anodec.feedforward.FeedforwardPI` keeps its PI, period, range and plan options in the
    sidecar and its ensemble's tensors in the ``.pt`` file (its cached plans are not saved: planning is
    deterministic, the loaded controller plans the same). A :class:`~anodec.feedforward.PreviewPI` is the
    JSON alone, like a PID (its PI, window weights, horizon and band).

    Parameters
    ----------
    module : NeuralODEModel, NeuralODEController, PID or FeedforwardPI
        What to save.
    path : str or pathlib.Path
        Target without suffix (a ``.pt`` or ``.json`` suffix is dropped; other dots are kept).
    seed : int, optional
        Seed of the run that trained it.
    data_hash : str, optional
        Hash of the training data (:meth:`anodec.ProbingData.fingerprint`).
    extra : dict, optional
        Further JSON-serialisable metadata (training config, losses).
    dt : float, optional
        Sample period (s) it was trained for (needed by :func:`anodec.export`).
    ranges : dict, optional
        ``u_min``, ``u_max``, ``phi_min``, ``phi_max`` of the rig.
    overwrite : bool
        Replace an existing checkpoint of that name (default: refuse).

    Returns
    -------
    pathlib.Path
        The ``.pt`` file (for a PID, the ``.json`` file).

    Raises
    ------
    FileExistsError
        If ``<path>.pt`` or ``<path>.json`` exists and ``overwrite`` is false,
        or a concurrent save of the name won.

    Examples
    --------
    >>> save(PID(kp=2.0, ki=30.0), "runs/pi")  # doctest: +SKIP
    PosixPath('runs/pi.json')
    >>> load("runs/pi")  # doctest: +SKIP
    PID(kp=2.0, ki=30.0, kd=0.0, u_min=-6.0, u_max=6.0, feedforward=0.0, derivative_filter=0.02, anti_windup=True)
    """
    kind = type(module).__name__
    if kind not in _KINDS:
        raise TypeError(f"can only save {_KINDS}, got {kind}")
    from .feedforward import FeedforwardPI, PreviewPI

    if isinstance(module, (FeedforwardPI, PreviewPI)) and dt is not None and not math.isclose(float(dt), module.dt, rel_tol=1e-9):
        raise ValueError(f"dt={dt!r} s, but the {kind} is made for dt={module.dt!r} s")
    base = _base(path)
    weights, side = _with(base, ".pt"), _with(base, ".json")
    sidecar = {
        "class": kind,
        "hyperparameters": None,
        "seed": seed,
        "data_hash": data_hash,
        "dt": dt,
        "ranges": ranges,
        "anodec_version": __version__,
        "torch_version": torch.__version__,
        "n_parameters": 0,
        "extra": extra or {},
    }
    if isinstance(module, (PID, PreviewPI)):
        if isinstance(module, PreviewPI):  # JSON only too: the PI, the window's weights, its horizon and band
            sidecar["hyperparameters"] = {"pid": {name: getattr(module.pid, name) for name in _PID_FIELDS},
                                          "weights": [float(w) for w in module.weights], "horizon": module.horizon,
                                          "band": [float(b) for b in module.band], "dt": module.dt}
            sidecar["dt"] = module.dt if dt is None else dt
            sidecar["n_parameters"] = int(module.weights.size)
        else:
            sidecar["hyperparameters"] = {name: getattr(module, name) for name in _PID_FIELDS}
        data = json.dumps(sidecar, indent=2, default=str).encode()
        side.parent.mkdir(parents=True, exist_ok=True)
        with folder_lock(side.parent) as locked:
            if locked:
                settle_unit([weights, side])
            if not overwrite and weights.exists():  # a neural checkpoint of that name
                raise _exists(weights)
            # a stale .pt of a neural checkpoint replaced by this one goes in the same commit
            write_unit([(side, data)], overwrite=overwrite, remove=[weights], exists=_exists)
        return side
    if isinstance(module, FeedforwardPI):  # the PI and options in the sidecar, the ensemble's tensors in the .pt
        sidecar["hyperparameters"] = {"pid": {name: getattr(module.pid, name) for name in _PID_FIELDS}, "dt": module.dt,
                                      "phi_range": list(module.phi_range), "options": dataclasses.asdict(module.options),
                                      "models": [m.hyperparameters() for m in module.models]}
        sidecar["dt"] = module.dt if dt is None else dt
        sidecar["n_parameters"] = sum(p.numel() for m in module.models for p in m.parameters())
        state = {f"models.{i}.{k}": v.detach().clone() for i, m in enumerate(module.models) for k, v in m.state_dict().items()}
    else:
        sidecar["hyperparameters"] = module.hyperparameters()
        sidecar["n_parameters"] = sum(p.numel() for p in module.parameters())
        state = {k: v.detach().clone() for k, v in module.state_dict().items()}
    buf = io.BytesIO()
    torch.save(state, buf)
    blob = buf.getvalue()
    sidecar["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    data = json.dumps(sidecar, indent=2, default=str).encode()
    write_unit([(weights, blob), (side, data)], overwrite=overwrite, exists=_exists)
    return weights


def recover(path: str | os.PathLike) -> str | None:
    """Finish or undo what a :func:`save` of ``path`` that was killed left.

    A save killed after its files were complete is finished (``"completed"``);
    one killed earlier left nothing under the names, and its leftovers are
    removed (``"discarded"``); None: nothing was left. :func:`save` does
    this itself before it writes.
    """
    base = _base(path)
    if not base.parent.is_dir():
        return None
    with folder_lock(base.parent):
        return settle_unit([_with(base, ".pt"), _with(base, ".json")])


def _number(value: object, *, positive: bool = False) -> bool:
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    return ok and (not positive or value > 0)  # pyright: ignore[reportOperatorIssue]


def _check_sidecar(meta: dict, side: Path) -> None:
    """Types of the sidecar's fields (before anything uses them)."""
    def bad(field: str, want: str) -> CheckpointError:
        text = repr(meta[field])
        return CheckpointError(f"{side}: field {field!r} must be {want}, got {text if len(text) < 80 else text[:77] + '...'}")

    kind = meta.get("class")
    if not isinstance(kind, str) or kind not in _KINDS:
        raise CheckpointError(f"{side}: field 'class' must be one of {_KINDS}, got {kind!r}")
    if not isinstance(meta.get("hyperparameters", {}), dict):
        raise bad("hyperparameters", "an object")
    for field, types, want in (("seed", (int,), "an integer or null"), ("data_hash", (str,), "a string or null"),
                               ("anodec_version", (str,), "a string"), ("torch_version", (str,), "a string"),
                               ("n_parameters", (int,), "an integer")):
        value = meta.get(field)
        if value is not None and (isinstance(value, bool) or not isinstance(value, types)):
            raise bad(field, want)
    if meta.get("dt") is not None and not _number(meta["dt"], positive=True):
        raise bad("dt", "a sample period > 0 (s) or null")
    ranges = meta.get("ranges")
    if ranges is not None and not (isinstance(ranges, dict) and all(_number(v) for v in ranges.values())):
        raise bad("ranges", "an object of finite numbers (u_min, u_max, phi_min, phi_max) or null")
    if meta.get("extra") is not None and not isinstance(meta["extra"], dict):
        raise bad("extra", "an object")


def read_sidecar(path: str | os.PathLike) -> dict:
    """Read and check the JSON sidecar of a checkpoint (``path`` with or without suffix).

    Raises
    ------
    CheckpointError
        Missing, oversized, not a JSON object, or a field of the wrong type.
    """
    sidecar = _with(_base(path), ".json")
    if not sidecar.exists():
        raise CheckpointError(f"{sidecar}: sidecar missing; a checkpoint is a .pt file plus a .json file "
                              "(a PID checkpoint: the .json file alone)")
    meta = read_json(sidecar, CheckpointError)
    _check_sidecar(meta, sidecar)
    return meta


def load(path: str | os.PathLike) -> NeuralODEModel | NeuralODEController | PID | FeedforwardPI | PreviewPI:
    """Load a checkpoint written by :func:`save`.

    Everything read from the files is checked before anything is built: the
    sidecar's field types, the weights' SHA-256, ``latent_size`` (at most
    :data:`MAX_LATENT_SIZE`, and that of the stored tensors, so a sidecar
    cannot make this allocate more than the weights file holds), then the
    names, shapes, dtypes and finiteness of the tensors.

    Parameters
    ----------
    path : str or pathlib.Path
        ``.pt`` or ``.json`` file, or their base name.

    Returns
    -------
    NeuralODEModel, NeuralODEController, PID or FeedforwardPI
        A module with ``requires_grad=False``, the PID, or the feedforward controller.

    Raises
    ------
    CheckpointError
        If a file is missing, the weights do not match the sidecar's hash,
        class or hyperparameters, or the class is unknown (the message names
        the file and the field).
    """
    base = _base(path)
    weights = _with(base, ".pt")
    side = _with(base, ".json")
    meta = read_sidecar(base)
    kind = meta["class"]
    hp = dict(meta.get("hyperparameters", {}))
    if kind == "PID":
        return _load_pid(hp, side)
    if kind == "PreviewPI":
        return _load_preview(hp, side)
    if not weights.exists():
        raise CheckpointError(f"{weights}: weights file missing")
    want = meta.get("weights_sha256")
    if not isinstance(want, str) or len(want) != 64:
        raise CheckpointError(f"{side}: field 'weights_sha256' missing or not a SHA-256 hex digest (got {want!r}); "
                              "refusing to load unchecked weights")
    data = weights.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != want:
        raise CheckpointError(f"{weights}: sha256 {digest[:12]}… does not match the sidecar's {want[:12]}…")
    try:
        state = torch.load(io.BytesIO(data), weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a damaged checkpoint
        raise CheckpointError(f"{weights}: cannot read the weights ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{weights}: expected a state_dict of tensors, got {type(state).__name__}")
    if kind == "FeedforwardPI":
        return _load_feedforward(hp, state, weights, side)
    return _module(kind, hp, state, weights, side)


def _module(kind: str, hp: dict, state: dict, weights: Path, side: Path) -> NeuralODEModel | NeuralODEController:
    """Build ``kind`` from its sidecar hyperparameters and check and load its tensors ``state``."""
    hp = dict(hp)
    dtype_name = hp.pop("dtype", "float64")
    if dtype_name not in ("float32", "float64"):
        raise CheckpointError(f"{side}: hyperparameter 'dtype' must be 'float32' or 'float64', got {dtype_name!r}")
    dtype = getattr(torch, dtype_name)
    n = hp.get("latent_size")
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_LATENT_SIZE:
        raise CheckpointError(f"{side}: hyperparameter 'latent_size' must be an integer from 1 to {MAX_LATENT_SIZE}, "
                              f"got {n!r}")
    a1 = state.get("A1")
    if a1 is None or a1.dim() != 2 or a1.shape[0] != n:
        shape = None if a1 is None else tuple(a1.shape)
        raise CheckpointError(f"{weights}: tensor 'A1' has shape {shape}, but {side.name}'s hyperparameter "
                              f"latent_size={n} needs {n} rows: the weights and the sidecar do not belong together")
    try:  # its size is now that of the stored tensors
        module = _CLASSES[kind](**hp, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{side}: hyperparameters {hp} do not build a {kind}: {exc}") from None
    expected = module.state_dict()
    for name, tensor in state.items():
        ref = expected.get(name)
        if ref is not None and tensor.dtype != ref.dtype:
            raise CheckpointError(f"{weights}: tensor {name!r} has dtype {str(tensor.dtype).removeprefix('torch.')}, "
                                  f"expected {str(ref.dtype).removeprefix('torch.')} (hyperparameter dtype={dtype_name})")
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise CheckpointError(f"{weights}: tensor {name!r} has {bad} non-finite value(s) (NaN/inf)")
    try:
        module.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"{weights}: weights do not fit {kind}({hp}): {exc}") from None
    return module.requires_grad_(False)


def _load_pid(hp: dict, side: Path) -> PID:
    """The PID of a JSON-only checkpoint (every stored field checked)."""
    missing = [f for f in _PID_FIELDS if f not in hp]
    unknown = sorted(set(hp) - set(_PID_FIELDS))
    if missing or unknown:
        raise CheckpointError(f"{side}: a PID checkpoint's hyperparameters are {list(_PID_FIELDS)}; missing {missing}, "
                              f"unknown {unknown}")
    for name in _PID_FIELDS:
        ok = isinstance(hp[name], bool) if name == "anti_windup" else _number(hp[name])
        if not ok:
            want = "true or false" if name == "anti_windup" else "a finite number"
            raise CheckpointError(f"{side}: hyperparameter {name!r} must be {want}, got {hp[name]!r}")
    try:
        return PID(**hp)
    except ValueError as exc:
        raise CheckpointError(f"{side}: hyperparameters {hp} do not build a PID: {exc}") from None


def _pid_of(hp: dict, want: tuple[str, ...], kind: str, side: Path) -> PID:
    """The PI of a controller built on one (``hp["pid"]``), after checking ``hp`` has exactly the fields ``want``."""
    if sorted(hp) != sorted(want):
        raise CheckpointError(f"{side}: a {kind} checkpoint's hyperparameters are {list(want)}, got {sorted(hp)}")
    if not isinstance(hp["pid"], dict):
        raise CheckpointError(f"{side}: hyperparameter 'pid' must be an object, got {hp['pid']!r}")
    return _load_pid(dict(hp["pid"]), side)


def _load_feedforward(hp: dict, state: dict, weights: Path, side: Path) -> "FeedforwardPI":
    """The :class:`~anodec.feedforward.FeedforwardPI` of a checkpoint: its PI, options and every model checked."""
    from .feedforward import FeedforwardOptions, FeedforwardPI

    pid = _pid_of(hp, ("pid", "dt", "phi_range", "options", "models"), "FeedforwardPI", side)
    models_hp, options = hp["models"], hp["options"]
    if not (isinstance(models_hp, list) and models_hp and all(isinstance(m, dict) for m in models_hp)):
        raise CheckpointError(f"{side}: hyperparameter 'models' must be a non-empty list of objects")
    phi_range = hp["phi_range"]
    if not (isinstance(phi_range, list) and len(phi_range) == 2 and all(_number(v) for v in phi_range)):
        raise CheckpointError(f"{side}: hyperparameter 'phi_range' must be [phi_min, phi_max], got {phi_range!r}")
    if not _number(hp["dt"], positive=True):
        raise CheckpointError(f"{side}: hyperparameter 'dt' must be a sample period > 0 (s), got {hp['dt']!r}")
    prefixes = {k.split(".", 2)[1] for k in state if k.startswith("models.") and k.count(".") >= 2}
    if set(state) != {k for k in state if k.startswith("models.")} or prefixes != {str(i) for i in range(len(models_hp))}:
        raise CheckpointError(f"{weights}: tensors must be models.<i>.<name> for i < {len(models_hp)} (the sidecar's "
                              f"models), got {sorted(state)[:6]}")
    models = []
    for i, mhp in enumerate(models_hp):
        sub = {k.split(".", 2)[2]: v for k, v in state.items() if k.startswith(f"models.{i}.")}
        models.append(_module("NeuralODEModel", mhp, sub, weights, side))
    try:
        opts = FeedforwardOptions(**options) if isinstance(options, dict) else None
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{side}: hyperparameter 'options' {options!r} does not build FeedforwardOptions: {exc}") from None
    if opts is None:
        raise CheckpointError(f"{side}: hyperparameter 'options' must be an object, got {options!r}")
    try:
        return FeedforwardPI(pid, models, float(hp["dt"]), (float(phi_range[0]), float(phi_range[1])), opts)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{side}: does not build a FeedforwardPI: {exc}") from None


def _load_preview(hp: dict, side: Path) -> "PreviewPI":
    """The :class:`~anodec.feedforward.PreviewPI` of a JSON-only checkpoint (every field checked)."""
    from .feedforward import PreviewPI

    pid = _pid_of(hp, ("pid", "weights", "horizon", "band", "dt"), "PreviewPI", side)
    weights, band, horizon = hp["weights"], hp["band"], hp["horizon"]
    if not (isinstance(weights, list) and all(_number(w) for w in weights)):
        raise CheckpointError(f"{side}: hyperparameter 'weights' must be a list of finite numbers")
    if not (isinstance(band, list) and len(band) == 2 and all(_number(b) for b in band)):
        raise CheckpointError(f"{side}: hyperparameter 'band' must be [low, high], got {band!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or not 1 <= horizon <= 100_000:
        raise CheckpointError(f"{side}: hyperparameter 'horizon' must be an integer from 1 to 100000, got {horizon!r}")
    if not _number(hp["dt"], positive=True):
        raise CheckpointError(f"{side}: hyperparameter 'dt' must be a sample period > 0 (s), got {hp['dt']!r}")
    try:
        return PreviewPI(pid, np.asarray(weights, dtype=float), horizon, (float(band[0]), float(band[1])), float(hp["dt"]))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{side}: does not build a PreviewPI: {exc}") from None
