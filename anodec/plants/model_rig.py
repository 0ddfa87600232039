"""A learned model used as a plant: :class:`ModelRig` (a :class:`~anodec.Rig`)."""

from __future__ import annotations

import copy

import torch

from ..integration import rk4_step
from ..models import NeuralODEModel
from ..pipeline import ProbingData
from ._sim import finite_command

__all__ = ["ModelRig"]


class ModelRig:
    """A learned :class:`~anodec.models.NeuralODEModel` used as a plant (a :class:`~anodec.rig.Rig`).

    ``reset()`` zeroes the latent state (the model's saturated start);
    ``step(u)`` holds ``u`` for one period (one RK4 step). With it any
    controller can be tried on the model, e.g. the PI baseline, to check
    whether the model is good enough for control design: a model that
    predicts an open-loop trial well can still get the closed loop wrong.

    Parameters
    ----------
    model : NeuralODEModel
        The model (float64 copy is used).
    dt, u_min, u_max, phi_min, phi_max : float
        The Rig attributes (take them from the real rig or the dataset).
    """

    def __init__(self, model: NeuralODEModel, dt: float, u_min: float, u_max: float, phi_min: float, phi_max: float) -> None:
        self.model = copy.deepcopy(model).double().requires_grad_(False)
        self.dt, self.u_min, self.u_max, self.phi_min, self.phi_max = float(dt), float(u_min), float(u_max), float(phi_min), float(phi_max)
        self._xi = torch.zeros(1, self.model.latent_size, dtype=torch.float64)

    @classmethod
    def from_dataset(cls, model: NeuralODEModel, dataset: ProbingData) -> "ModelRig":
        """With the sampling and ranges of ``dataset``."""
        return cls(model, dataset.dt, dataset.u_min, dataset.u_max, dataset.phi_min, dataset.phi_max)

    def reset(self) -> float:
        """Zero the latent state; return the predicted start angle."""
        self._xi.zero_()
        return float(self.model.output(self._xi)[0])

    def step(self, u: float) -> float:
        """Hold ``u`` (clipped) for one period; return the predicted angle (NaN or inf: ValueError)."""
        held = torch.tensor([min(max(finite_command(u, "ModelRig"), self.u_min), self.u_max)], dtype=torch.float64)
        self._xi = rk4_step(lambda t, xi: self.model.rhs(xi, held), 0.0, self._xi, self.dt)
        return float(self.model.output(self._xi)[0])
