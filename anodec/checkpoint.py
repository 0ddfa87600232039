"""Save and load trained models and controllers: a ``state_dict`` plus a JSON sidecar.

``<name>.pt`` holds the tensors (loaded with ``torch.load(weights_only=True)``),
``<name>.json`` the class, its hyperparameters, the seed, a hash of the
training data, the package version and anything else passed as ``extra``.
Both files are written atomically.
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
    """A checkpoint is missing, inconsistent or of an unknown kind."""


def config_hash(config: dict) -> str:
    """SHA-256 of a JSON-serialisable configuration (keys sorted)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def save(module: NeuralODEModel | NeuralODEController, path: str | os.PathLike, *, seed: int | None = None, data_hash: str | None = None, extra: dict | None = None,
         dt: float | None = None, ranges: dict | None = None) -> Path:
    """Save a model or controller to ``path.pt`` + ``path.json``.

    Parameters
    ----------
    module : NeuralODEModel or NeuralODEController
        What to save.
    path : str or pathlib.Path
        Target without suffix (a ``.pt`` suffix is accepted and replaced).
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

    Returns
    -------
    pathlib.Path
        The ``.pt`` file.
    """
    kind = type(module).__name__
    if kind not in _CLASSES:
        raise TypeError(f"can only save {sorted(_CLASSES)}, got {kind}")
    base = Path(path).with_suffix("")
    weights = base.with_suffix(".pt")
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
    atomic_write(base.with_suffix(".json"), lambda fh: fh.write(json.dumps(sidecar, indent=2, default=str).encode()))
    return weights


def read_sidecar(path: str | os.PathLike) -> dict:
    """Read the JSON sidecar of a checkpoint (``path`` with or without suffix)."""
    sidecar = Path(path).with_suffix(".json")
    if not sidecar.exists():
        raise CheckpointError(f"{sidecar}: sidecar missing; a checkpoint is a .pt file plus a .json file")
    try:
        return json.loads(sidecar.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{sidecar}: not valid JSON ({exc})") from None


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
    base = Path(path).with_suffix("")
    weights = base.with_suffix(".pt")
    meta = read_sidecar(base)
    if not weights.exists():
        raise CheckpointError(f"{weights}: weights file missing")
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    if meta.get("weights_sha256") not in (None, digest):
        raise CheckpointError(f"{weights}: sha256 {digest[:12]}… does not match the sidecar's {meta['weights_sha256'][:12]}…")
    kind = meta.get("class")
    if kind not in _CLASSES:
        raise CheckpointError(f"{base.with_suffix('.json')}: field 'class' must be one of {sorted(_CLASSES)}, got {kind!r}")
    hp = dict(meta.get("hyperparameters", {}))
    dtype = getattr(torch, hp.pop("dtype", "float64"))
    module = _CLASSES[kind](**hp, dtype=dtype)
    state = torch.load(weights, weights_only=True)
    try:
        module.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"{weights}: weights do not fit {kind}({hp}): {exc}") from None
    return module.requires_grad_(False)
