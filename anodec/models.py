"""The neural-ODE plant model of eq. (model_ode).

``dxi/dt = tanh(A1 [xi; u] + b1)``, ``phi_hat = A2 xi + b2``, ``xi(0) = 0``.
With the paper's latent size 9 it has exactly 109 parameters.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["NeuralODEModel", "init_uniform"]


def init_uniform(shape: tuple[int, ...], fan_in: int, generator: torch.Generator, dtype: torch.dtype) -> nn.Parameter:
    """A parameter drawn from ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` (the ``nn.Linear`` default).

    Parameters
    ----------
    shape : tuple of int
        Parameter shape.
    fan_in : int
        Number of inputs of the layer.
    generator : torch.Generator
        Seeded generator (no global RNG is used).
    dtype : torch.dtype
        Floating-point type.

    Returns
    -------
    torch.nn.Parameter
    """
    bound = 1.0 / math.sqrt(fan_in)
    values = torch.rand(shape, generator=generator, dtype=torch.float64) * (2 * bound) - bound
    return nn.Parameter(values.to(dtype))


class NeuralODEModel(nn.Module):
    """Neural-ODE approximation of the plant's input-output map (paper eq. model_ode).

    Parameters
    ----------
    latent_size : int
        Dimension of the latent state ``xi`` (9 in the paper).
    seed : int
        Seed of the parameter initialisation.
    dtype : torch.dtype
        Floating-point type of the parameters.

    Attributes
    ----------
    A1 : torch.nn.Parameter
        ``(L, L+1)``; the last column multiplies the input ``u``.
    b1 : torch.nn.Parameter
        ``(L,)``.
    A2 : torch.nn.Parameter
        ``(1, L)``.
    b2 : torch.nn.Parameter
        ``(1,)``.
    """

    def __init__(self, latent_size: int = 9, *, seed: int = 0, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if int(latent_size) != latent_size or latent_size < 1:
            raise ValueError(f"latent_size must be a positive integer, got {latent_size!r}")
        self.latent_size = int(latent_size)
        gen = torch.Generator().manual_seed(int(seed))
        n = self.latent_size
        self.A1 = init_uniform((n, n + 1), n + 1, gen, dtype)
        self.b1 = init_uniform((n,), n + 1, gen, dtype)
        self.A2 = init_uniform((1, n), n, gen, dtype)
        self.b2 = nn.Parameter(torch.zeros(1, dtype=dtype))

    def rhs(self, xi: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Time derivative of the latent state.

        Parameters
        ----------
        xi : torch.Tensor
            ``(B, L)`` latent states.
        u : torch.Tensor
            ``(B,)`` inputs.

        Returns
        -------
        torch.Tensor
            ``(B, L)``.
        """
        return torch.tanh(xi @ self.A1[:, :-1].T + u[:, None] * self.A1[:, -1] + self.b1)

    def output(self, xi: torch.Tensor) -> torch.Tensor:
        """Predicted angle ``A2 xi + b2``, shape ``(B,)``."""
        return xi @ self.A2[0] + self.b2[0]

    def forward(self, u: torch.Tensor, dt: float = 0.01, backend: str = "fast", **kwargs) -> torch.Tensor:
        """Simulate the model for a batch of recorded inputs.

        Parameters
        ----------
        u : torch.Tensor
            ``(B, N)`` input samples; linearly interpolated between samples.
        dt : float
            Sample period (s).
        backend : {"fast", "torch", "torchdiffeq"}
            Integrator, see :func:`anodec.integration.simulate_model`.
        **kwargs
            Passed to the integrator (e.g. ``method`` for torchdiffeq).

        Returns
        -------
        torch.Tensor
            ``(B, N)`` predicted angles.
        """
        from .integration import simulate_model

        return simulate_model(self, u, dt=dt, backend=backend, **kwargs)

    def hyperparameters(self) -> dict:
        """Constructor arguments, for the checkpoint sidecar."""
        return {"latent_size": self.latent_size, "dtype": str(self.A1.dtype).removeprefix("torch.")}

    def extra_repr(self) -> str:
        """``latent_size=9, parameters=109`` inside ``NeuralODEModel(...)`` (torch's ``repr`` hook)."""
        return f"latent_size={self.latent_size}, parameters={sum(p.numel() for p in self.parameters())}"
