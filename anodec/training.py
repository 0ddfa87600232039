"""Model learning (eq. model_learning) and controller learning (eq. controller_learning).

Both loops use Adam (lr 1e-3) with global gradient-norm clipping 1.0, show a
tqdm bar, keep a snapshot of the best parameters, stop cleanly when the loss
becomes NaN or inf, and return the best result so far on Ctrl-C.
"""

from __future__ import annotations

import copy
import functools
import math
import numbers
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm.auto import tqdm

from ._hold import check_hold
from .controllers import NeuralODEController
from .integration import simulate_closed_loop, simulate_model
from .models import NeuralODEModel

__all__ = ["FitResult", "LOSSES", "fit_model", "fit_controller", "fit_controller_ensemble", "model_loss", "controller_loss"]


@dataclass
class FitResult:
    """What a training run did.

    Attributes
    ----------
    history : dict of list
        ``step``, ``train_loss`` (every step) and ``val_step``, ``val_loss``
        (before training, then every ``val_every`` steps; ``val_step`` counts
        the steps done).
    best_step : int
        Steps done when the returned snapshot was taken (0: the initial parameters).
    best_val_loss : float
        Validation loss of the returned snapshot.
    stopped : str
        ``"completed"``, ``"nan"`` (a non-finite loss stopped training) or
        ``"interrupted"`` (Ctrl-C).
    elapsed_s : float
        Wall time of the loop.
    steps_done : int
        Optimizer steps taken.
    snapshots : dict
        ``{steps: (best_step, parameters)}`` for each step count asked for in
        ``snapshot_steps``: the snapshot a run of that many steps would have
        returned (empty unless asked).
    """

    history: dict = field(default_factory=lambda: {"step": [], "train_loss": [], "val_step": [], "val_loss": []})
    best_step: int = 0
    best_val_loss: float = math.inf
    stopped: str = "completed"
    elapsed_s: float = 0.0
    steps_done: int = 0
    snapshots: dict = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:
        return (f"FitResult({self.stopped}, {self.steps_done} steps, best at step {self.best_step} with validation loss "
                f"{self.best_val_loss:.4g}, {self.elapsed_s:.3g} s)")


#: the error norms of the training losses: ``"squared"`` (both of the authors' codes) or ``"absolute"`` (the paper's text)
LOSSES = ("squared", "absolute")


def _check_loss(loss: str) -> str:
    """``loss`` if it is one of :data:`LOSSES`, else a ValueError naming it."""
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    return loss


def _error(diff: torch.Tensor, loss: str) -> torch.Tensor:
    return diff**2 if loss == "squared" else torch.abs(diff)


def model_loss(model: NeuralODEModel, u: torch.Tensor, phi: torch.Tensor, dt: float, backend: str,
               hold: str = "linear", weights: torch.Tensor | None = None, loss: str = "squared") -> torch.Tensor:
    """Mean squared (``loss="absolute"``: absolute) prediction error over all trials and time points.

    ``hold``: see :func:`simulate_model`. ``weights`` (the shape of ``phi``): the
    weighted mean instead (0: a padded sample that does not count).
    """
    err = _error(simulate_model(model, u, dt=dt, backend=backend, hold=hold) - phi, _check_loss(loss))
    return torch.mean(err) if weights is None else torch.sum(weights * err) / weights.sum()


def controller_loss(
    model: NeuralODEModel, controller: NeuralODEController, reference: torch.Tensor, dt: float, backend: str, lam: float,
    hold: str = "linear", loss: str = "squared",
) -> torch.Tensor:
    """Mean squared (``loss="absolute"``: absolute) tracking error plus ``lam * ||theta_c||_2``.

    ``hold``: see :func:`simulate_closed_loop`.
    """
    phi_hat, _ = simulate_closed_loop(model, controller, reference, dt=dt, backend=backend, hold=hold)
    norm = torch.sqrt(sum(torch.sum(p**2) for p in controller.parameters()))  # pyright: ignore[reportArgumentType]
    return torch.mean(_error(reference - phi_hat, _check_loss(loss))) + lam * norm


def _as_tensor(name: str, x, dtype: torch.dtype) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x, dtype=np.float64)).to(dtype)
    if t.ndim != 2:
        raise ValueError(f"{name} must have shape (n_trials, N), got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        trial, sample = torch.nonzero(~torch.isfinite(t))[0].tolist()
        raise ValueError(f"{name} contains NaN or inf (trial {trial}, sample {sample})")
    return t


class _Adam:
    """Global-norm clipping and Adam, as ``clip_grad_norm_`` and ``torch.optim.Adam`` do them, op for op.

    The same arithmetic in the same order as torch's foreach clip and
    single-tensor Adam (default betas and eps, no weight decay; on CPU each
    ``torch._foreach_*`` call runs the single-tensor op per tensor), without the
    ``Optimizer`` machinery (hooks, profiler records, state dicts), which cost
    about as much as the arithmetic on a model this small. The parameters come
    out the same bits (``tests/test_training.py`` compares the two). A
    parameter without a gradient is skipped, and its step count is its own, as
    in torch.
    """

    def __init__(self, params, lr: float, clip: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        if not (isinstance(lr, numbers.Real) and math.isfinite(lr) and lr >= 0):
            raise ValueError(f"lr must be a finite learning rate >= 0, got {lr!r}")
        if not (isinstance(clip, numbers.Real) and clip > 0):
            raise ValueError(f"clip must be a gradient-norm bound > 0 (inf: no clipping), got {clip!r}")
        self.params = list(params)
        self.lr, self.clip, self.eps = lr, float(clip), eps  # lr as given: torch computes its step size with it
        self.beta1, self.beta2 = betas
        self._state: dict[int, list] = {}  # parameter index -> [steps, exp_avg, exp_avg_sq]

    @torch.no_grad()
    def step(self, grads: list) -> None:
        """Clip ``grads`` (one per parameter, None: no gradient) in place and update the parameters."""
        live = [(i, g) for i, g in enumerate(grads) if g is not None]
        if not live:
            return
        gs = [g for _, g in live]
        norms = torch._foreach_norm(gs, 2.0)
        total_norm = torch.linalg.vector_norm(torch.stack(norms), 2.0)
        clip_coef = self.clip / (total_norm + 1e-6)
        torch._foreach_mul_(gs, torch.clamp(clip_coef, max=1.0))
        groups: dict[float, list] = {}  # parameters by step count (one group unless some had no gradient)
        for i, grad in live:
            state = self._state.get(i)
            if state is None:
                p = self.params[i]
                state = self._state[i] = [0.0, torch.zeros_like(p, memory_format=torch.preserve_format),
                                          torch.zeros_like(p, memory_format=torch.preserve_format)]
            state[0] += 1.0
            groups.setdefault(state[0], []).append((i, grad))
        beta1, beta2, lr, eps = self.beta1, self.beta2, self.lr, self.eps
        for step, members in groups.items():
            # torch's single-tensor Adam per parameter: on CPU each foreach call runs that same kernel per tensor
            params = [self.params[i] for i, _ in members]
            grads_ = [g for _, g in members]
            exp_avgs = [self._state[i][1] for i, _ in members]
            exp_avg_sqs = [self._state[i][2] for i, _ in members]
            torch._foreach_lerp_(exp_avgs, grads_, 1 - beta1)
            torch._foreach_mul_(exp_avg_sqs, beta2)
            torch._foreach_addcmul_(exp_avg_sqs, grads_, grads_, value=1 - beta2)
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            step_size = lr / bias_correction1
            bias_correction2_sqrt = bias_correction2**0.5
            denom = torch._foreach_sqrt(exp_avg_sqs)
            torch._foreach_div_(denom, bias_correction2_sqrt)
            torch._foreach_add_(denom, eps)
            torch._foreach_addcdiv_(params, exp_avgs, denom, value=-step_size)


def _adam_step(opt: _Adam, params: list, loss_fn) -> float:
    """One optimizer step through autograd; a non-finite loss leaves the parameters alone."""
    for p in params:
        p.grad = None
    loss = loss_fn()
    value = float(loss.detach())
    if math.isfinite(value):
        loss.backward()
        opt.step([p.grad for p in params])
    return value


def _model_step_fn(model: NeuralODEModel, u: torch.Tensor, phi: torch.Tensor, dt: float, backend: str, hold: str,
                   weights: torch.Tensor | None, lr: float, clip: float, loss: str = "squared"):
    """``fit_model``'s optimizer step as a function of no arguments returning the training loss.

    With ``backend="fast"`` the loss and gradients come from the kernels
    without autograd (:class:`anodec.kernels._ModelObjective`, the same bits).
    """
    params = list(model.parameters())
    opt = _Adam(params, lr, clip)
    if backend != "fast":
        return lambda: _adam_step(opt, params, lambda: model_loss(model, u, phi, dt, backend, hold, weights=weights,
                                                                  loss=loss))
    from .kernels import _ModelObjective

    objective = _ModelObjective(u, phi, dt, hold, weights, loss=loss)

    def step() -> float:
        value, grads = objective(*params)
        if grads is not None:
            opt.step(grads)
        return value

    return step


def _run(steps, step_fn, val_fn, val_every, params_of, progress, desc, snapshot_steps=()) -> tuple[FitResult, dict]:
    """Shared optimisation loop: snapshot, NaN stop, Ctrl-C (``snapshot_steps``: see ``FitResult.snapshots``)."""
    keep = {int(k) for k in snapshot_steps}
    result = FitResult()
    best = copy.deepcopy(params_of())
    result.best_val_loss = float(val_fn())
    result.history["val_step"].append(0)
    result.history["val_loss"].append(result.best_val_loss)
    start = time.perf_counter()
    bar = tqdm(total=steps, desc=desc, disable=not progress, mininterval=0.5, leave=False)
    try:
        for step in range(steps):
            loss = step_fn()
            result.steps_done = step + 1
            if not math.isfinite(loss):
                result.stopped = "nan"
                break
            result.history["step"].append(step)
            result.history["train_loss"].append(loss)
            if (step + 1) % val_every == 0 or step + 1 == steps or step + 1 in keep:
                val = float(val_fn())
                result.history["val_step"].append(step + 1)
                result.history["val_loss"].append(val)
                if math.isfinite(val) and val < result.best_val_loss:
                    result.best_val_loss, result.best_step = val, step + 1
                    best = copy.deepcopy(params_of())
                bar.set_postfix(loss=f"{loss:.3g}", val=f"{val:.3g}", best=f"{result.best_val_loss:.3g}", refresh=False)
            if step + 1 in keep:
                result.snapshots[step + 1] = (result.best_step, copy.deepcopy(best))
            bar.update(1)
    except KeyboardInterrupt:
        result.stopped = "interrupted"
    finally:
        bar.close()
        result.elapsed_s = time.perf_counter() - start
    return result, best


def fit_model(
    u_train,
    phi_train,
    u_val,
    phi_val,
    *,
    dt: float = 0.01,
    steps: int = 50_000,
    lr: float = 1e-3,
    clip: float = 1.0,
    latent_size: int = 9,
    seed: int = 0,
    val_every: int = 10,
    backend: str = "fast",
    dtype: torch.dtype = torch.float32,
    progress: bool = True,
    init: NeuralODEModel | None = None,
    hold: str = "linear",
    mask_train=None,
    loss: str = "squared",
) -> tuple[NeuralODEModel, FitResult]:
    """Learn the neural-ODE model from input-output trials (paper Sec. III-B).

    All training trials form one batch. The model with the lowest validation
    loss (checked every ``val_every`` steps) is returned: early stopping.

    Parameters
    ----------
    u_train, phi_train : array_like
        ``(n_train, N)`` inputs (bar) and measured angles (rad).
    u_val, phi_val : array_like
        ``(n_val, N)`` validation trials (the paper's 6th trial).
    dt : float
        Sample period (s).
    steps : int
        Adam steps (50,000 in the paper).
    lr : float
        Adam learning rate.
    clip : float
        Global gradient L2-norm clip.
    latent_size : int
        Model latent size (9 in the paper).
    seed : int
        Seed of the initialisation.
    val_every : int
        Validation period in steps.
    backend : str
        Integrator backend (see :mod:`anodec.integration`).
    dtype : torch.dtype
        Floating-point type of the parameters and data (float32: the fast
        kernels are about twice as fast as in float64, and gradients agree
        with the float64 reference to about 1e-5).
    progress : bool
        Show a tqdm bar.
    init : NeuralODEModel, optional
        Start from a copy of these parameters (a warm start; ``latent_size`` and
        ``seed`` are then ignored) instead of a fresh initialisation.
    hold : {"linear", "zoh"}
        How the model sees the recorded input between samples: linearly
        interpolated (the paper's recipe) or held over each period, as the
        plant applied it (see :func:`~anodec.integration.simulate_model`).
    mask_train : array_like, optional
        ``(n_train, N)`` weights of the training samples (1: counts, 0: padding),
        for trials shorter than ``N`` padded at their end: the loss is the
        weighted mean. Padding after a trial's end cannot change the prediction
        before it (the rollout is causal). None: every sample counts.
    loss : {"squared", "absolute"}
        The error norm of the training and validation loss: squared (both of the
        authors' codes) or absolute (the paper's eq. model_learning as written).

    Returns
    -------
    model : NeuralODEModel
        The best model (parameters frozen: ``requires_grad=False``).
    result : FitResult
        Loss history and stop reason.
    """
    check_hold(hold)
    _check_loss(loss)
    u_tr, y_tr = _as_tensor("u_train", u_train, dtype), _as_tensor("phi_train", phi_train, dtype)
    u_va, y_va = _as_tensor("u_val", u_val, dtype), _as_tensor("phi_val", phi_val, dtype)
    if u_tr.shape != y_tr.shape:
        raise ValueError(f"u_train {tuple(u_tr.shape)} and phi_train {tuple(y_tr.shape)} must have the same shape")
    if u_va.shape != y_va.shape:
        raise ValueError(f"u_val {tuple(u_va.shape)} and phi_val {tuple(y_va.shape)} must have the same shape")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if init is None:
        model = NeuralODEModel(latent_size, seed=seed, dtype=dtype)
    else:
        model = NeuralODEModel(init.latent_size, seed=seed, dtype=dtype)
        model.load_state_dict({k: v.to(dtype) for k, v in init.state_dict().items()})
        model.requires_grad_(True)
    w = None
    if mask_train is not None:
        w = _as_tensor("mask_train", mask_train, dtype)
        if w.shape != u_tr.shape or bool((w < 0).any()) or not float(w.sum()) > 0:
            raise ValueError(f"mask_train must be non-negative weights of shape {tuple(u_tr.shape)}, not all 0; "
                             f"got shape {tuple(w.shape)}")

    step_fn = _model_step_fn(model, u_tr, y_tr, dt, backend, hold, w, lr, clip, loss)

    def val_fn() -> float:
        with torch.no_grad():
            return float(model_loss(model, u_va, y_va, dt, backend, hold, loss=loss))

    result, best = _run(int(steps), step_fn, val_fn, max(1, int(val_every)), model.state_dict, progress, "model")
    model.load_state_dict(best)
    model.requires_grad_(False)
    return model, result


def fit_controller(
    model: NeuralODEModel,
    *,
    phi_min: float,
    phi_max: float,
    u_min: float,
    u_max: float,
    duration: float = 5.0,
    dt: float = 0.01,
    steps: int = 12_000,
    batch_size: int = 50,
    lam: float = 4e-4,
    lr: float = 1e-3,
    clip: float = 1.0,
    latent_size: int = 5,
    seed: int = 0,
    val_every: int = 100,
    n_val: int = 25,
    backend: str = "fast",
    progress: bool = True,
    hold: str = "linear",
    same_sample: bool = False,
    minibatches: int = 1,
    loss: str = "squared",
) -> tuple[NeuralODEController, FitResult]:
    """Learn the neural-ODE controller in closed loop with a frozen model (Sec. III-C).

    Each step makes ``minibatches`` Adam updates (1: the paper's), each on
    ``batch_size`` constant references drawn anew from ``U(phi_min, phi_max)``
    (seeded). The returned controller is the one with the lowest loss on a
    fixed grid of ``n_val`` constant references, checked every ``val_every``
    steps; this guards against a late divergence.

    Parameters
    ----------
    model : NeuralODEModel
        The learned plant model (not modified).
    phi_min, phi_max : float
        Range of the training references (rad).
    u_min, u_max : float
        Controller output range (bar).
    duration : float
        Closed-loop horizon ``T`` (s).
    dt : float
        Sample period and RK4 step (s).
    steps : int
        Adam steps (12,000 in the paper).
    batch_size : int
        References per step (50 in the paper).
    lam : float
        Weight of ``||theta_c||_2`` (4e-4 in the paper).
    lr, clip : float
        Adam learning rate and global gradient-norm clip.
    latent_size : int
        Controller latent size (5 in the paper).
    seed : int
        Seed of the initialisation and the reference draws.
    val_every, n_val : int
        Validation period and number of validation references.
    backend : str
        Integrator backend.
    progress : bool
        Show a tqdm bar.
    hold : {"linear", "zoh"}
        Train on the continuous closed loop (the paper's recipe) or on the
        sampled loop exactly as deployed: ``u_k``, ``phi_k`` and the reference
        held over each period (see :func:`~anodec.integration.simulate_closed_loop`).
    same_sample : bool
        Learn the authors' form of the controller, ``u_k`` read after the step that
        takes ``phi_k`` (:class:`~anodec.controllers.NeuralODEController`); it is
        meant for the sampled loop (``hold="zoh"``), where it is what is deployed.
    minibatches : int
        Adam updates per step: the authors' trainers count a step as an epoch of
        this many minibatches (``steps * minibatches`` updates in all).
    loss : {"squared", "absolute"}
        The error norm of the tracking loss (see :data:`LOSSES`).

    Returns
    -------
    controller : NeuralODEController
    result : FitResult
    """
    check_hold(hold)
    _check_loss(loss)
    if isinstance(minibatches, bool) or int(minibatches) != minibatches or minibatches < 1:
        raise ValueError(f"minibatches must be a positive integer, got {minibatches!r}")
    if not phi_min < phi_max:
        raise ValueError(f"phi_min must be < phi_max, got phi_min={phi_min!r}, phi_max={phi_max!r}")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    dtype = model.A1.dtype
    n = int(round(duration / dt))
    frozen = copy.deepcopy(model).requires_grad_(False)
    controller = NeuralODEController(latent_size, u_min, u_max, seed=seed, dtype=dtype, same_sample=same_sample,
                                     dt=dt if same_sample else None)
    params = list(controller.parameters())
    opt = _Adam(params, lr, clip)
    gen = torch.Generator().manual_seed(int(seed) + 1)
    val_ref = torch.linspace(phi_min, phi_max, n_val, dtype=dtype)[:, None].expand(n_val, n).contiguous()

    def update() -> float:
        levels = phi_min + (phi_max - phi_min) * torch.rand(batch_size, 1, generator=gen, dtype=torch.float64)
        reference = levels.to(dtype).expand(batch_size, n).contiguous()
        return _adam_step(opt, params, lambda: controller_loss(frozen, controller, reference, dt, backend, lam, hold, loss))

    def step_fn() -> float:
        if minibatches == 1:
            return update()
        return float(np.mean([update() for _ in range(int(minibatches))]))

    def val_fn() -> float:
        with torch.no_grad():
            return float(controller_loss(frozen, controller, val_ref, dt, backend, lam, hold, loss))

    result, best = _run(int(steps), step_fn, val_fn, max(1, int(val_every)), controller.state_dict, progress, "controller")
    controller.load_state_dict(best)
    controller.requires_grad_(False)
    return controller, result


def fit_controller_ensemble(
    models,
    init: NeuralODEController,
    references: torch.Tensor,
    val_references: torch.Tensor,
    *,
    dt: float = 0.01,
    steps: int = 1500,
    batch_size: int = 16,
    lam: float = 1e-3,
    lr: float = 1e-3,
    clip: float = 1.0,
    worst_case: bool = False,
    seed: int = 0,
    val_every: int = 50,
    backend: str = "fast",
    progress: bool = True,
    snapshot_steps: tuple[int, ...] = (),
    hold: str = "linear",
) -> tuple[NeuralODEController, FitResult]:
    """Learn a controller in closed loop with an ensemble of frozen models, from a given start.

    Each step draws ``batch_size`` rows of ``references`` (seeded) and minimises
    the tracking MSE averaged over the models (``worst_case``: the largest of
    the models' MSEs) plus ``lam * ||theta_c - theta_init||_2``: a pull towards
    the starting controller (for :func:`~anodec.controllers.pi_controller`, the
    PI), not towards zero. Entries marked 0 in ``init.structural`` (if present)
    are not changed. The snapshot with the lowest loss on ``val_references`` wins.

    Parameters
    ----------
    models : sequence of NeuralODEModel
        The frozen plant models (one for no ensemble).
    init : NeuralODEController
        The starting controller (copied, not modified).
    references, val_references : torch.Tensor
        ``(P, N)`` pool of training references and ``(V, N)`` validation references (rad).
    dt : float
        Sample period (s).
    steps, batch_size : int
        Adam steps and references per step.
    lam : float
        Weight of the distance to ``init``.
    lr, clip : float
        Adam learning rate and gradient-norm clip.
    worst_case : bool
        Minimise the worst model's loss instead of the mean.
    seed : int
        Seed of the batch draws.
    val_every : int
        Validation period (steps).
    backend : str
        Integrator backend.
    progress : bool
        Show a tqdm bar.
    snapshot_steps : tuple of int
        Step counts at which to keep the snapshot a shorter run would have returned
        (``result.snapshots``, parameters as state dicts).
    hold : {"linear", "zoh"}
        ``"zoh"``: train on the sampled loop exactly as deployed (see
        :func:`~anodec.integration.simulate_closed_loop`).

    Returns
    -------
    controller : NeuralODEController
    result : FitResult
    """
    models = list(models)
    if not models:
        raise ValueError("models must hold at least one NeuralODEModel")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    dtype = init.A1.dtype
    refs = _as_tensor("references", references, dtype)
    vals = _as_tensor("val_references", val_references, dtype)
    frozen = [copy.deepcopy(m).requires_grad_(False) for m in models]
    controller = copy.deepcopy(init).requires_grad_(True)
    anchor = {k: v.detach().clone() for k, v in init.state_dict().items()}
    masks = {name: mask.to(dtype) for name, mask in init.structural.items()}
    for name, mask in masks.items():
        getattr(controller, name).register_hook(functools.partial(torch.mul, other=mask))
    params = list(controller.parameters())
    opt = _Adam(params, lr, clip)
    gen = torch.Generator().manual_seed(int(seed) + 11)

    def loss_on(reference: torch.Tensor) -> torch.Tensor:
        losses = torch.stack([torch.mean((reference - simulate_closed_loop(m, controller, reference, dt=dt,
                                                                           backend=backend, hold=hold)[0]) ** 2)
                              for m in frozen])
        track = losses.max() if worst_case else losses.mean()
        dist = torch.sqrt(sum(torch.sum((p - anchor[n]) ** 2) for n, p in controller.named_parameters()) + 1e-12)  # pyright: ignore[reportArgumentType]
        return track + lam * dist

    def step_fn() -> float:
        idx = torch.randint(0, refs.shape[0], (int(batch_size),), generator=gen)
        batch = refs[idx].contiguous()
        return _adam_step(opt, params, lambda: loss_on(batch))

    def val_fn() -> float:
        with torch.no_grad():
            return float(loss_on(vals))

    result, best = _run(int(steps), step_fn, val_fn, max(1, int(val_every)), controller.state_dict, progress,
                        "controller", snapshot_steps)
    controller.load_state_dict(best)
    controller.requires_grad_(False)
    return controller, result


def _snapshot_controllers(controller: NeuralODEController, result: FitResult) -> list[tuple[int, NeuralODEController]]:
    """The controllers of ``result.snapshots`` as ``[(steps, controller), ...]``, shortest run first.

    ``controller`` (the run's result) gives the class and hyperparameters; each copy
    gets one snapshot's parameters.
    """
    out = []
    for steps in sorted(result.snapshots):
        c = copy.deepcopy(controller)
        c.load_state_dict(result.snapshots[steps][1])
        out.append((steps, c))
    return out
