"""Save and load trained models and controllers: a ``state_dict`` plus a JSON sidecar.

``<name>.pt`` holds the tensors (loaded with ``torch.load(weights_only=True)``),
``<name>.json`` the class, its hyperparameters, the seed, a hash of the
training data, the package version and anything else passed as ``extra``.
Both files are written atomically; nothing is overwritten unless asked
(``overwrite=True``); a name with dots is kept whole (``run.v2`` -> ``run.v2.pt``).
Loading checks everything and raises :class:`CheckpointError` on any failure:
a missing or mismatching ``weights_sha256``, an unreadable file, tensors whose
names, shapes or dtypes do not fit the class, non-finite weights.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch

from ._io import atomic_write
from ._version import __version__
from .controllers import NeuralODEController
from .models import NeuralODEModel

__all__ = ["save", "load", "read_sidecar", "config_hash", "CheckpointError"]

_CLASSES = {"NeuralODEModel": NeuralODEModel, "NeuralODEController": NeuralODEController}


class CheckpointError(ValueError):
    """A checkpoint is missing, inconsistent, damaged or of an unknown kind (every load failure)."""


def _base(path) -> Path:
    """The checkpoint's base name: ``path`` without a ``.pt`` / ``.json`` suffix (other dots kept)."""
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".pt", ".json") else p


def _with(base: Path, suffix: str) -> Path:
    return base.with_name(base.name + suffix)


def config_hash(config: dict) -> str:
    """SHA-256 of a JSON-serialisable configuration (keys sorted)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def save(module: NeuralODEModel | NeuralODEController, path: str | os.PathLike, *, seed: int | None = None, data_hash: str | None = None, extra: dict | None = None,
         dt: float | None = None, ranges: dict | None = None, overwrite: bool = False) -> Path:
    """Save a model or controller to ``path.pt`` + ``path.json``.

    Parameters
    ----------
    module : NeuralODEModel or NeuralODEController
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
        The ``.pt`` file.

    Raises
    ------
    FileExistsError
        If ``<path>.pt`` or ``<path>.json`` exists and ``overwrite`` is false.
    """
    kind = type(module).__name__
    if kind not in _CLASSES:
        raise TypeError(f"can only save {sorted(_CLASSES)}, got {kind}")
    base = _base(path)
    weights = _with(base, ".pt")
    if not overwrite:
        for p in (weights, _with(base, ".json")):
            if p.exists():
                raise FileExistsError(f"{p}: exists; refusing to overwrite a checkpoint (choose another name, "
                                      "or pass overwrite=True)")
    sidecar = {
        "class": kind,
        "hyperparameters": module.hyperparameters(),
        "seed": seed,
        "data_hash": data_hash,
        "dt": dt,
        "ranges": ranges,
        "anodec_version": __version__,
        "torch_version": torch.__version__,
        "n_parameters": sum(p.numel() for p in module.parameters()),
        "extra": extra or {},
    }
    state = {k: v.detach().clone() for k, v in module.state_dict().items()}
    atomic_write(weights, lambda fh: torch.save(state, fh))
    sidecar["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    atomic_write(_with(base, ".json"), lambda fh: fh.write(json.dumps(sidecar, indent=2, default=str).encode()))
    return weights


def read_sidecar(path: str | os.PathLike) -> dict:
    """Read the JSON sidecar of a checkpoint (``path`` with or without suffix)."""
    sidecar = _with(_base(path), ".json")
    if not sidecar.exists():
        raise CheckpointError(f"{sidecar}: sidecar missing; a checkpoint is a .pt file plus a .json file")
    try:
        meta = json.loads(sidecar.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise CheckpointError(f"{sidecar}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{sidecar}: expected a JSON object, got {type(meta).__name__}")
    return meta


def load(path: str | os.PathLike) -> NeuralODEModel | NeuralODEController:
    """Load a checkpoint written by :func:`save`.

    Parameters
    ----------
    path : str or pathlib.Path
        ``.pt`` file or its base name.

    Returns
    -------
    NeuralODEModel or NeuralODEController
        With ``requires_grad=False``.

    Raises
    ------
    CheckpointError
        If a file is missing, the weights do not match the sidecar's hash or
        class, or the class is unknown.
    """
    base = _base(path)
    weights = _with(base, ".pt")
    side = _with(base, ".json")
    meta = read_sidecar(base)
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
    kind = meta.get("class")
    if kind not in _CLASSES:
        raise CheckpointError(f"{side}: field 'class' must be one of {sorted(_CLASSES)}, got {kind!r}")
    hp = meta.get("hyperparameters", {})
    if not isinstance(hp, dict):
        raise CheckpointError(f"{side}: field 'hyperparameters' must be an object, got {hp!r}")
    hp = dict(hp)
    dtype_name = hp.pop("dtype", "float64")
    if dtype_name not in ("float32", "float64"):
        raise CheckpointError(f"{side}: hyperparameter 'dtype' must be 'float32' or 'float64', got {dtype_name!r}")
    dtype = getattr(torch, dtype_name)
    try:
        module = _CLASSES[kind](**hp, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{side}: hyperparameters {hp} do not build a {kind}: {exc}") from None
    try:
        import io

        state = torch.load(io.BytesIO(data), weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a damaged checkpoint
        raise CheckpointError(f"{weights}: cannot read the weights ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{weights}: expected a state_dict of tensors, got {type(state).__name__}")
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
