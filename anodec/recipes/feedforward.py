"""The two-degree-of-freedom recipe: ``design(rig, recipe="feedforward")``.

It runs the PI-loop recipe (:class:`~anodec.recipes.robust.RobustRecipe`, its ``base``) and then
adds a reference feedforward planned through that recipe's model ensemble, in closed loop with
the tuned PI (:class:`~anodec.feedforward.FeedforwardPI`). The references a user tracks are
planned trajectories, known before each trial: the controller plans each one when its trial
starts (:class:`~anodec.protocols.PreviewRuntime`).

The plant decides, as in the PI-loop recipe: the feedforward controller runs on the PI-loop
recipe's loop references (training references, never evaluation ones), and replaces what that
recipe kept only if it beats it. The loop references are splines; the default rule,
``keep_rule="families"``, adds a constant and a step reference (drawn with them, from the same
training stream) and keeps the feedforward only if it is no worse on any family and better by
``keep_margin`` on the mean of the three families' ratios. ``"mean"`` (the default before: the PI
stays in the loop, so the feedforward is not the all-or-nothing bet a trained controller is) asks
for the margin on the loop references' mean, ``"every"`` (the PI-loop recipe's own rule for its
trained candidates) on each of them. On the plant suite the mean rule kept a preview that was
worse on the resonant link's evaluation steps and splines on every seed
(``benchmarks/feedforward/README.md``). Each candidate's RMSE predicted by the models is logged beside the
measured one (``config["history"]``), so the models' closed-loop fidelity can be read off every
design.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..controllers import PID
from ..feedforward import FeedforwardOptions, FeedforwardPI, PreviewOptions, PreviewPI, fit_preview, predict_closed_loop, preview_horizon
from ..pipeline import DesignResult
from ..protocols import Rig, RigLimits
from ..signals import time_grid
from ._base import DesignRun, check_hold_still
from ._robust_parts import reference_pool
from .robust import ROBUST, RobustRecipe, _rig_trials, loop_pool, loop_references

__all__ = ["FeedforwardRecipe", "FEEDFORWARD", "KEEP_RULES", "family_references"]

#: the feedforward recipe's keep rules (:attr:`FeedforwardRecipe.keep_rule`)
KEEP_RULES = ("every", "mean", "families", "always")


def family_references(base: RobustRecipe, lo: float, hi: float, n: int, dt: float, seed: int) -> np.ndarray:
    """The constant and the step reference ``keep_rule="families"`` adds: the two references of the loop pool's draw
    that precede :func:`~anodec.recipes.robust.loop_references` (training references, never evaluation ones)."""
    return loop_pool(base, lo, hi, n, dt, seed)[:2]


def _predicted_rmse_deg(models, pid: PID, refs: np.ndarray, dt: float, plans: np.ndarray | None) -> float:
    """The models' mean (over models and references) predicted RMSE (deg) of ``clip(plan + PI)`` on ``refs``."""
    phi = predict_closed_loop(models, pid, refs, dt, plans)
    return float(np.degrees(np.sqrt(((phi - refs[None]) ** 2).mean(axis=2))).mean())


@dataclass(frozen=True)
class FeedforwardRecipe:
    """Options of the feedforward recipe (module docstring).

    Attributes
    ----------
    base : RobustRecipe
        The PI-loop recipe run first: its tuned PI is the feedback, its ensemble the models.
    kind : {"preview", "plan"}
        ``"preview"`` (the default: the better of the two on the scoreboard, ``benchmarks/feedforward/summary.md``):
        ``"plan"``: a :class:`~anodec.feedforward.FeedforwardPI`, which optimises each reference's feedforward
        through the models before its trial (the host needs the models at run time). ``"preview"``: a
        :class:`~anodec.feedforward.PreviewPI`, a feedforward of the reference window ``[t, t + H)``
        trained here in closed loop on the models on references like the tracked ones (``H`` from the
        models, :func:`~anodec.feedforward.preview_horizon`); the board needs only the window.
    plan : FeedforwardOptions
        How each reference's feedforward is optimised (``kind="plan"``).
    preview : PreviewOptions
        How the preview weights are trained (``kind="preview"``).
    pool_size : int
        Training references of the preview (drawn like the PI-loop recipe's, from another seed).
    keep_margin : float
        The feedforward controller replaces the PI-loop recipe's pick only if its rig RMSE is lower by
        more than this fraction (on each loop reference or on their mean, ``keep_rule``).
    keep_rule : {"every", "mean", "families", "always"}
        ``"families"``: a constant and a step reference join the loop references (what the base kept runs
        on them too: four more trials), and the feedforward is kept if, per family (constant, step,
        spline), its mean RMSE ratio to the base's is at most 1, and the mean of those ratios is below
        ``1 - keep_margin``. ``"always"``: the feedforward controller is returned whatever the rig says
        (its loop trials still run and are logged): the ablation that shows what the rig check buys.
    family_slack : float
        ``keep_rule="families"``: a family's ratio may be up to ``1 + family_slack`` (default 0: no family worse).
    horizon : int, optional
        The preview's window in samples; None (default): from the models (:func:`~anodec.feedforward.preview_horizon`).
        ``horizon=1`` is the no-preview ablation: a feedforward of the present reference only.
    """

    base: RobustRecipe = ROBUST
    kind: str = "preview"
    plan: FeedforwardOptions = FeedforwardOptions()
    preview: PreviewOptions = PreviewOptions()
    pool_size: int = 128
    keep_margin: float = 0.05
    keep_rule: str = "families"
    family_slack: float = 0.0
    horizon: int | None = None

    name = "feedforward"

    def __post_init__(self) -> None:
        if not isinstance(self.base, RobustRecipe):
            raise ValueError(f"FeedforwardRecipe.base must be a RobustRecipe, got {type(self.base).__name__}")
        if not self.base.integral:
            raise ValueError("FeedforwardRecipe.base must have integral=True: the feedforward's feedback is its tuned PI")
        if self.kind not in ("plan", "preview"):
            raise ValueError(f"FeedforwardRecipe.kind must be 'plan' or 'preview', got {self.kind!r}")
        if not isinstance(self.preview, PreviewOptions):
            raise ValueError(f"FeedforwardRecipe.preview must be a PreviewOptions, got {type(self.preview).__name__}")
        if isinstance(self.pool_size, bool) or int(self.pool_size) != self.pool_size or self.pool_size < 1:
            raise ValueError(f"FeedforwardRecipe.pool_size must be an integer >= 1, got {self.pool_size!r}")
        if not isinstance(self.plan, FeedforwardOptions):
            raise ValueError(f"FeedforwardRecipe.plan must be a FeedforwardOptions, got {type(self.plan).__name__}")
        if not (math.isfinite(self.keep_margin) and 0 <= self.keep_margin < 1):
            raise ValueError(f"FeedforwardRecipe.keep_margin must be in [0, 1), got {self.keep_margin!r}")
        if self.horizon is not None and (isinstance(self.horizon, bool) or int(self.horizon) != self.horizon or self.horizon < 1):
            raise ValueError(f"FeedforwardRecipe.horizon must be None or an integer >= 1 (samples), got {self.horizon!r}")
        if not (math.isfinite(self.family_slack) and 0 <= self.family_slack < 1):
            raise ValueError(f"FeedforwardRecipe.family_slack must be in [0, 1), got {self.family_slack!r}")
        if self.keep_rule not in KEEP_RULES:
            raise ValueError(f"FeedforwardRecipe.keep_rule must be one of {', '.join(map(repr, KEEP_RULES))}, got {self.keep_rule!r}")

    def design(self, rig: Rig, *, seed: int, trial_duration: float, run: DesignRun) -> DesignResult:
        """Design with :attr:`base`, then plan and rig-check the feedforward (module docstring).

        Returns
        -------
        DesignResult
            As the PI-loop recipe's, with ``config["recipe"] = "feedforward"``, ``config["feedforward"]``
            (the loop references' measured and predicted RMSEs of the feedforward and of what the base kept,
            and which was kept) and the feedforward's rig time added to ``rig_time_s``. ``controller`` is a
            :class:`~anodec.feedforward.FeedforwardPI` when it was kept.
        """
        result = self.base.design(rig, seed=seed, trial_duration=trial_duration, run=run)
        return self.after_base(rig, result, seed=seed, trial_duration=trial_duration, run=run)

    def after_base(self, rig: Rig, result: DesignResult, *, seed: int, trial_duration: float, run: DesignRun) -> DesignResult:
        """The recipe's second half: the feedforward on ``result``, what :attr:`base` designed on ``rig`` just before.

        :meth:`design` is ``after_base(rig, base.design(rig, ...), ...)``; the scoreboard calls the halves itself
        to design the two kinds from one base design (on a copy of the rig as it was after it).
        """
        from dataclasses import asdict

        config = dict(result.config)
        if "interrupted" in config:  # the base was cut short and returned its best so far
            return result
        limits = RigLimits.of(rig)
        dt = limits.dt
        gains = config["pi_start"]
        # the tuned PI start (the PID the base kept, when it kept one): the feedback
        feedback = PID(kp=float(gains["kp"]), ki=float(gains["ki"]), kd=0.0, u_min=limits.u_min, u_max=limits.u_max)
        n = time_grid(trial_duration, dt).size
        lo, hi = config["reachable_band"]
        refs = loop_references(self.base, lo, hi, n, dt, seed)
        try:
            run.stage = "feedforward"
            phi_range = (limits.phi_min, limits.phi_max)
            ff: Any
            if self.kind == "plan":
                ff = FeedforwardPI(feedback, result.ensemble, dt, phi_range, self.plan)
                ff.prepare(list(refs))
            else:
                horizon = preview_horizon(result.ensemble, feedback, (lo, hi), dt, n) if self.horizon is None else int(self.horizon)
                pool = reference_pool(lo, hi, n, self.pool_size, dt=dt, seed=seed + 7919)
                weights = fit_preview(result.ensemble, feedback, pool, dt, horizon=horizon, band=(lo, hi),
                                      phi_range=phi_range, options=self.preview, seed=seed)
                ff = PreviewPI(feedback, weights, horizon, (lo, hi), dt)
            history: list = []
            rig_time = [0.0]
            kept_label = next((h["chosen"] for h in config["history"] if "chosen" in h), None)
            kept = next((h for h in reversed(config["history"]) if h.get("candidate") == kept_label), None)
            if kept is None:  # the base ran no loop rounds: score its controller here
                _rig_trials(rig, result.controller, refs, None, history, "kept", rig_time, run)
                kept = history[-1]
            base_rmses = list(kept["rig_rmse_per_reference_deg"])
            families = ["spline"] * len(refs)
            if self.keep_rule == "families":  # a constant and a step, drawn with the loop references, run first
                extra = family_references(self.base, lo, hi, n, dt, seed)
                base_extra = _rig_trials(rig, result.controller, extra, None, history, "kept (families)", rig_time, run)[1]
                refs, families, base_rmses = np.concatenate([extra, refs]), ["constant", "step", *families], base_extra + base_rmses
            _, ff_rmses = _rig_trials(rig, ff, refs, None, history, "feedforward", rig_time, run)
        except KeyboardInterrupt:
            if run.on_interrupt == "continue":
                return DesignResult(result.model, result.controller, result.dataset, result.model_fit, result.controller_fit,
                                    {**config, "recipe": "feedforward", "interrupted": run.stage, "kept": "base"},
                                    ensemble=result.ensemble)
            raise run.interrupted(dataset=result.dataset, model=result.model, model_fit=result.model_fit,
                                  controller=result.controller, controller_fit=result.controller_fit) from None
        family_ratios = {f: float(np.mean([r / r0 for r, r0, g in zip(ff_rmses, base_rmses, families, strict=True) if g == f]))
                         for f in dict.fromkeys(families)}
        if self.keep_rule == "always":
            wins = True
        elif self.keep_rule == "every":
            wins = all(r < (1.0 - self.keep_margin) * r0 for r, r0 in zip(ff_rmses, base_rmses, strict=True))
        elif self.keep_rule == "families":
            wins = (max(family_ratios.values()) <= 1.0 + self.family_slack
                    and float(np.mean(list(family_ratios.values()))) < 1.0 - self.keep_margin)
        else:
            wins = float(np.mean(ff_rmses)) < (1.0 - self.keep_margin) * float(np.mean(base_rmses))
        plans = np.stack([ff.plan(r) if isinstance(ff, FeedforwardPI) else ff.feedforward(r) for r in refs])
        summary = {
            "kind": self.kind, "options": asdict(self.plan if self.kind == "plan" else self.preview),
            **({"horizon": ff.horizon, "horizon_s": ff.horizon * dt} if isinstance(ff, PreviewPI) else {}),
            "keep_margin": self.keep_margin, "keep_rule": self.keep_rule,
            "kept": "feedforward" if wins else f"base ({kept_label or 'its pick'})",
            "base_rig_rmse_per_reference_deg": [float(r) for r in base_rmses],
            "feedforward_rig_rmse_per_reference_deg": [float(r) for r in ff_rmses],
            "check_families": families, "family_ratios": family_ratios,
            "pi_predicted_rmse_deg": _predicted_rmse_deg(result.ensemble, feedback, refs, dt, None),
            "feedforward_predicted_rmse_deg": _predicted_rmse_deg(result.ensemble, feedback, refs, dt, plans),
            "trials": history,
        }
        config.update(recipe="feedforward", feedforward=summary, rig_time_s=config["rig_time_s"] + rig_time[0])
        if wins:  # else the base's own check stands (config["hold_still"])
            check_hold_still(config, ff_rmses, history[-1]["hold_still_rmse_per_reference_deg"],
                             "on the rig, on the feedforward's check references")
        controller = ff if wins else result.controller
        return DesignResult(result.model, controller, result.dataset, result.model_fit, result.controller_fit, config,
                            ensemble=result.ensemble)


#: the recipe's defaults
FEEDFORWARD = FeedforwardRecipe()

