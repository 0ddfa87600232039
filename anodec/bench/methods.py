"""Controller-design methods of the scoreboard, and their registry.

A method is a function ``method(task) -> Design``: it gets a fresh rig (and
may use it for as much rig time as it needs, which it reports) and returns a
controller, or ``None`` when it does not apply to the plant. Register new
recipes with :func:`register_method`; ``python -m anodec.bench --methods NAME``
then scores them beside the others. A method that cannot run at some budgets
registers a ``check(budget) -> reason or None`` with it; :func:`cannot_run`
asks it before any task of the sweep starts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from ..controllers import PID

if TYPE_CHECKING:
    from ..protocols import Controller, ControllerRuntime

__all__ = [
    "Task",
    "Design",
    "METHODS",
    "CHECKS",
    "register_method",
    "cannot_run",
    "anodec_rig_time",
    "Budget",
    "PAPER_BUDGET",
    "QUICK_BUDGET",
    "ROBUST_VARIANTS",
    "robust_recipe",
    "robust_rig_time",
    "feedforward_recipe",
    "feedforward_rig_time",
]


@dataclass(frozen=True)
class Budget:
    """Step counts and grid sizes of one sweep.

    Attributes
    ----------
    model_steps, controller_steps : int
        Adam steps of the ANODEC recipe (paper: 50,000 and 12,000).
    n_trials : int
        ANODEC probing trials (paper: 6), each as long as the plant's evaluation trial.
    oracle_grid : int
        Points per axis of the oracle's coarse (kp, ki) grid.
    oracle_refine : int
        Refinement rounds of the oracle grid (3 x 3 around the best, step halved in log).
    n_references : int or None
        Evaluation references per plant (None: all 16).
    """

    model_steps: int = 50_000
    controller_steps: int = 12_000
    n_trials: int = 6
    oracle_grid: int = 9
    oracle_refine: int = 2
    n_references: int | None = None


#: the methods' default budgets (paper scale for the paper recipe)
PAPER_BUDGET = Budget()
#: ``--quick``: tiny step counts and grids, for tests (numbers meaningless)
QUICK_BUDGET = Budget(model_steps=20, controller_steps=5, n_trials=3, oracle_grid=3, oracle_refine=0, n_references=3)


@dataclass(frozen=True)
class Task:
    """One (plant, seed, method) cell of the sweep."""

    plant: str
    seed: int
    method: str
    budget: Budget

    @property
    def key(self) -> tuple[str, int, str]:
        return (self.plant, self.seed, self.method)


@dataclass
class Design:
    """What a method returns.

    Attributes
    ----------
    controller : Controller, ControllerRuntime or None
        Anything :func:`anodec.evaluate` accepts; None: the method does not apply (``n/a``).
    rig_time_s : float
        Rig time used to design it (s).
    design_time_s : float
        Wall time of the design (s), rig simulation included.
    info : dict
        Method-specific details (gains, step counts ...), written to the designs CSV.
    note : str
        Why the method does not apply (with ``controller=None``).
    """

    controller: Controller | ControllerRuntime | None
    rig_time_s: float = 0.0
    design_time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    note: str = ""


METHODS: dict[str, Callable[[Task], Design]] = {}
#: ``check(budget) -> reason or None`` of the methods that cannot run at every budget
CHECKS: dict[str, Callable[[Budget], str | None]] = {}


def register_method(name: str, *, check: Callable[[Budget], str | None] | None = None):
    """Decorator: register ``fn(task) -> Design`` as scoreboard method ``name``.

    ``check(budget)``, if given, returns why the method cannot run at ``budget``
    (one line), or None when it can (see :func:`cannot_run`).
    """

    def deco(fn: Callable[[Task], Design]) -> Callable[[Task], Design]:
        if name in METHODS:
            raise ValueError(f"method {name!r} is already registered")
        METHODS[name] = fn
        if check is not None:
            CHECKS[name] = check
        return fn

    return deco


def cannot_run(method: str, budget: Budget) -> str | None:
    """Why ``method`` cannot run at ``budget`` (one line), or None when it can.

    Asked before running, so a sweep skips such a method with its reason instead of
    failing each of its tasks.

    Examples
    --------
    >>> from anodec.bench.methods import PAPER_BUDGET, QUICK_BUDGET, cannot_run
    >>> cannot_run("robust_cl_probe_3", PAPER_BUDGET) is None
    True
    >>> cannot_run("robust_cl_probe_3", QUICK_BUDGET)
    'closed_loop_probing=3 needs at least 4 probing trials, the budget has n_trials=3'
    """
    check = CHECKS.get(method)
    return check(budget) if check is not None else None


def anodec_rig_time(plant: str, budget: Budget) -> float:
    """Rig time (s) of the ANODEC recipe on ``plant``: its probing trials, ``n_trials x duration``."""
    from ..plants.suite import PLANTS

    return budget.n_trials * PLANTS[plant].duration


def _references(task: Task):
    from ..plants.suite import evaluation_references

    refs = evaluation_references(task.plant)
    return refs if task.budget.n_references is None else refs[: task.budget.n_references]


@register_method("pi_paper")
def _pi_paper(task: Task) -> Design:
    from ..plants.suite import make_plant, paper_pi_fits

    rig = make_plant(task.plant, task.seed)
    if not paper_pi_fits(rig):
        return Design(None, note=f"n/a: ranges u [{rig.u_min}, {rig.u_max}], phi [{rig.phi_min}, {rig.phi_max}] are not the paper's")
    return Design(PID(kp=2.0, ki=30.0, kd=0.0, u_min=float(rig.u_min), u_max=float(rig.u_max)), info={"kp": 2.0, "ki": 30.0})


def _tuned_design(task: Task, budget_s: float) -> Design:
    """:func:`anodec.tune_pid` on a fresh rig of ``task`` with ``budget_s`` of rig time."""
    from ..plants.suite import make_plant
    from ..tuning import tune_pid

    rig = make_plant(task.plant, task.seed)
    start = time.perf_counter()
    pid = tune_pid(rig, seed=task.seed, budget_s=budget_s)
    r = pid.tuning
    assert r is not None, "tune_pid attaches its TuneResult"
    info = {"kp": pid.kp, "ki": pid.ki, "budget_s": budget_s, "trials": r.trials, "aborted": r.aborted, "rule": r.rule,
            "ku": r.ku, "tu": r.tu, "train_rmse": r.best_cost}
    return Design(pid, rig_time_s=r.rig_time_s, design_time_s=time.perf_counter() - start, info=info)


@register_method("pi_tuned")
def _pi_tuned(task: Task) -> Design:
    """:func:`anodec.tune_pid` given the rig time of ``anodec_paper`` (its probing trials)."""
    return _tuned_design(task, anodec_rig_time(task.plant, task.budget))


def _grid_cost(task: Task, refs, kp: float, ki: float) -> float:
    from ..plants.suite import make_plant
    from ..tuning import pi_trial_cost

    rig = make_plant(task.plant, task.seed)
    pid = PID(kp=kp, ki=ki, kd=0.0, u_min=float(rig.u_min), u_max=float(rig.u_max))
    total = 0.0
    for _, _, ref in refs:
        c, _ = pi_trial_cost(rig, pid, ref)
        if not math.isfinite(c):
            return math.inf
        total += c
    return total / len(refs)


@register_method("pi_oracle")
def _pi_oracle(task: Task) -> Design:
    """Best PI on a log grid, scored by mean RMSE on the evaluation references themselves (an upper bound)."""
    from ..plants.suite import make_plant

    rig = make_plant(task.plant, task.seed)
    refs = _references(task)
    scale = (float(rig.u_max) - float(rig.u_min)) / (float(rig.phi_max) - float(rig.phi_min))
    g = task.budget.oracle_grid
    kps = scale * np.geomspace(0.01, 50.0, g)
    kis = scale * np.geomspace(0.01, 200.0, g)
    start = time.perf_counter()
    evaluated = 0
    costs = {}
    for kp in kps:
        for ki in kis:
            costs[(kp, ki)] = _grid_cost(task, refs, kp, ki)
            evaluated += 1
    (kp, ki), best = min(costs.items(), key=lambda kv: kv[1])
    step_p = math.log(kps[1] / kps[0]) if g > 1 else math.log(2.0)
    step_i = math.log(kis[1] / kis[0]) if g > 1 else math.log(2.0)
    for _ in range(task.budget.oracle_refine):
        step_p, step_i = step_p / 2, step_i / 2
        cands = [(kp * math.exp(a * step_p), ki * math.exp(b * step_i)) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]
        for c in cands:
            costs[c] = _grid_cost(task, refs, *c)
            evaluated += 1
        (kp, ki), best = min(costs.items(), key=lambda kv: kv[1])
    elapsed = time.perf_counter() - start
    pid = PID(kp=float(kp), ki=float(ki), kd=0.0, u_min=float(rig.u_min), u_max=float(rig.u_max))
    # rig time: every grid point on every evaluation reference (reported, not a fair budget: it is an upper bound)
    rig_time = evaluated * sum(ref.size for _, _, ref in refs) * float(rig.dt)
    return Design(pid, rig_time_s=rig_time, design_time_s=elapsed,
                  info={"kp": float(kp), "ki": float(ki), "grid_points": evaluated, "mean_rmse_on_grid": float(best)})


@register_method("anodec_paper")
def _anodec_paper(task: Task) -> Design:
    """The paper's recipe through :func:`anodec.design` (probing, model, controller)."""
    import torch

    from .. import design
    from ..plants.suite import PLANTS, make_plant

    torch.set_num_threads(1)
    spec = PLANTS[task.plant]
    rig = make_plant(task.plant, task.seed)
    b = task.budget
    start = time.perf_counter()
    result = design(rig, seed=task.seed, recipe="paper", model_steps=b.model_steps, controller_steps=b.controller_steps,
                    trial_duration=spec.duration, n_trials=b.n_trials, progress=False)
    elapsed = time.perf_counter() - start
    info = {"model_steps": b.model_steps, "controller_steps": b.controller_steps, "n_trials": b.n_trials,
            "model_best_step": result.model_fit.best_step, "controller_best_step": result.controller_fit.best_step,
            "model_val_loss": result.model_fit.best_val_loss, "train_time_s": result.config["train_time_s"]}
    return Design(result.controller, rig_time_s=anodec_rig_time(task.plant, b), design_time_s=elapsed, info=info)


#: Earlier defaults. Each variant is stated against the default it was measured beside, so its scoreboard row
#: stays reproducible by name after the default moves on: before the tuner's trials joined the models' data and
#: the keep rule became per reference (``_PREVIOUS``); before the rig snapshots (``_BEFORE_SNAPSHOTS``); and the
#: paper's controller class with no keep margin (``_PAPER_CLASS``, ``benchmarks/robust/paper_class``).
_PREVIOUS: dict[str, Any] = {"tuner_data": False, "keep_rule": "mean"}
_BEFORE_SNAPSHOTS: dict[str, Any] = {**_PREVIOUS, "rig_snapshots": ()}
_PAPER_CLASS: dict[str, Any] = {**_BEFORE_SNAPSHOTS, "anti_windup": False, "feedthrough": False, "keep_margin": 0.0}


def _against(base: dict[str, Any], variants: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {name: {**base, **changes} for name, changes in variants.items()}


#: the robust recipe and its ablations (``anodec.robust.RobustRecipe`` options that differ from the default)
ROBUST_VARIANTS: dict[str, dict[str, Any]] = {
    "anodec_robust": {},
    "robust_no_tuner_data": {"tuner_data": False},
    "robust_keep_mean": {"keep_rule": "mean"},
    "robust_previous_default": dict(_PREVIOUS),
    "robust_cl_probe_2": {"closed_loop_probing": 2},
    "robust_cl_probe_3": {"closed_loop_probing": 3},
    "robust_aw_zone": {"anti_windup_zone": 2.0},
    "robust_tune_6": {"tune_trials": 6.0},
    "robust_check_tuner": {"start_candidates": 2},
    "robust_tune_6_check": {"tune_trials": 6.0, "start_candidates": 2},
    **_against(_PREVIOUS, {"robust_loop_refs_3": {"loop_references": 3}}),
    **_against(_BEFORE_SNAPSHOTS, {
        "robust_no_snapshots": {},
        "robust_no_anti_windup": {"anti_windup": False},
        "robust_no_feedthrough": {"feedthrough": False},
        "robust_paper_class": {"anti_windup": False, "feedthrough": False, "keep_margin": 0.0},
        "robust_no_margin": {"keep_margin": 0.0},
        "robust_gain_30": {"gain_perturbation": 0.3},
        "robust_loop_2": {"loop_rounds": 2, "loop_references": 3},
        "robust_zoh": {"hold": "zoh"},
        "robust_lag_20ms": {"lag_perturbation": 0.02},
    }),
    **_against(_PAPER_CLASS, {
        "robust_no_loop": {"loop_rounds": 0},
        "robust_single_model": {"ensemble": 1},
        "robust_no_integral": {"integral": False},
        "robust_constant_refs": {"references": "constant"},
    }),
}


def robust_recipe(task: Task, **changes):
    """The :class:`~anodec.robust.RobustRecipe` of a scoreboard task: its defaults, capped by the sweep's budget.

    Step counts are the recipe's own unless the sweep's budget is smaller (``--quick``),
    and the ensemble is cut to ``n_trials - 1``.
    """
    from dataclasses import replace

    from ..robust import ROBUST

    b = task.budget
    r = replace(ROBUST, **changes)
    scale_m = min(1.0, b.model_steps / r.model_steps)
    scale_c = min(1.0, b.controller_steps / r.controller_steps)
    return replace(r, n_trials=min(r.n_trials, b.n_trials), ensemble=min(r.ensemble, b.n_trials - 1),
                   model_steps=max(1, int(r.model_steps * scale_m)), refit_steps=int(r.refit_steps * scale_m),
                   controller_steps=max(1, int(r.controller_steps * scale_c)),
                   retrain_steps=int(r.retrain_steps * scale_c),
                   pool_size=r.pool_size if scale_c == 1.0 else 32)


def _robust_check(changes: dict[str, Any]) -> Callable[[Budget], str | None]:
    """The probing-trial counts :class:`~anodec.robust.RobustRecipe` needs, against the budget's (capped as in :func:`robust_recipe`)."""

    def check(budget: Budget) -> str | None:
        from dataclasses import replace

        from ..robust import ROBUST

        r = replace(ROBUST, **changes)
        n_trials = min(r.n_trials, budget.n_trials)
        if n_trials < 2:
            return f"the robust recipe needs at least 2 probing trials (one validates), the budget has n_trials={budget.n_trials}"
        if r.closed_loop_probing > n_trials - 1:
            return (f"closed_loop_probing={r.closed_loop_probing} needs at least {r.closed_loop_probing + 1} probing trials, "
                    f"the budget has n_trials={budget.n_trials}")
        return None

    return check


def robust_rig_time(plant: str, budget: Budget, variant: str = "anodec_robust") -> float:
    """Nominal rig time (s) of ``variant`` (one of :data:`ROBUST_VARIANTS`) on ``plant``: tuner, probing and loop trials."""
    from ..plants.suite import PLANTS

    r = robust_recipe(Task(plant, 0, variant, budget), **ROBUST_VARIANTS[variant])
    candidates = (2 + len(r.snapshot_steps) + r.loop_rounds) if r.loop_rounds > 0 else 0
    if r._checks_tuner_pick:
        candidates += r.start_candidates - 1  # the tuner's runners-up on the loop references
    trials = r.tune_trials + r.n_trials + candidates * r.loop_references
    return trials * PLANTS[plant].duration


def _robust_method(name: str, changes: dict[str, Any]) -> Callable[[Task], Design]:
    def method(task: Task) -> Design:
        import torch

        from .. import design
        from ..plants.suite import PLANTS, make_plant

        torch.set_num_threads(1)
        spec = PLANTS[task.plant]
        recipe = robust_recipe(task, **changes)
        start = time.perf_counter()
        result = design(make_plant(task.plant, task.seed), seed=task.seed, recipe=recipe,
                        trial_duration=spec.duration, progress=False)
        elapsed = time.perf_counter() - start
        c = result.config
        chosen = next((h["chosen"] for h in c["history"] if "chosen" in h), "round 0")
        info = {"changes": changes, "identification": c["identification"], "pi_start": c["pi_start"],
                "chosen": chosen, "loop_stopped": c["loop_stopped"], "train_time_s": c["train_time_s"],
                "history": c["history"]}
        return Design(result.controller, rig_time_s=c["rig_time_s"], design_time_s=elapsed, info=info)

    method.__name__ = f"_{name}"
    method.__doc__ = f"The robust recipe (:mod:`anodec.robust`) with {changes or 'its defaults'}."
    return method


for _name, _changes in ROBUST_VARIANTS.items():
    register_method(_name, check=_robust_check(_changes))(_robust_method(_name, _changes))


@register_method("pi_tuned_robust", check=_robust_check(ROBUST_VARIANTS["anodec_robust"]))
def _pi_tuned_robust(task: Task) -> Design:
    """:func:`anodec.tune_pid` given the rig time of ``anodec_robust`` (the fair baseline for that recipe)."""
    return _tuned_design(task, robust_rig_time(task.plant, task.budget))


def _matched_pi(variant: str) -> Callable[[Task], Design]:
    def method(task: Task) -> Design:
        return _tuned_design(task, robust_rig_time(task.plant, task.budget, variant))

    method.__doc__ = f":func:`anodec.tune_pid` given the rig time of ``{variant}`` (its fair baseline)."
    return method


#: tuned PIs given the rig time of robust variants that use more of it than the default
for _variant in ("robust_tune_6", "robust_check_tuner", "robust_tune_6_check"):
    register_method(f"pi_tuned_{_variant}", check=_robust_check(ROBUST_VARIANTS[_variant]))(_matched_pi(_variant))


def feedforward_recipe(task: Task, **plan_changes):
    """The :class:`~anodec.recipes.FeedforwardRecipe` of a scoreboard task: its base is :func:`robust_recipe`'s.

    ``--quick`` budgets also cut the plan's and the preview's iterations (to 5) and the preview's pool (to 8).
    """
    from dataclasses import replace

    from ..recipes import FEEDFORWARD

    plan, preview, pool = replace(FEEDFORWARD.plan, **plan_changes), FEEDFORWARD.preview, FEEDFORWARD.pool_size
    if task.budget.controller_steps < PAPER_BUDGET.controller_steps // 10:
        plan = replace(plan, iterations=min(plan.iterations, 5))
        preview, pool = replace(preview, iterations=min(preview.iterations, 5)), min(pool, 8)
    return replace(FEEDFORWARD, base=robust_recipe(task), plan=plan, preview=preview, pool_size=pool)


def feedforward_rig_time(plant: str, budget: Budget, keep_rule: str = "mean") -> float:
    """Nominal rig time (s) of ``anodec_ff`` on ``plant``: ``anodec_robust``'s and the feedforward's loop trials
    (``keep_rule="families"``: and the base's and the feedforward's trials on its constant and step reference)."""
    from ..plants.suite import PLANTS

    r = robust_recipe(Task(plant, 0, "anodec_ff", budget))
    extra = r.loop_references * (1 if r.loop_rounds > 0 else 2)  # without rounds the base's pick is scored too
    extra += 4 if keep_rule == "families" else 0
    return robust_rig_time(plant, budget) + extra * PLANTS[plant].duration


@register_method("anodec_ff", check=_robust_check({}))
def _anodec_ff(task: Task) -> Design:
    """The feedforward recipe (:mod:`anodec.recipes.feedforward`) with ``kind="plan"``: ``anodec_robust``, then a
    feedforward planned per reference through its models."""
    return _ff_design(task, kind="plan", keep_rule="mean")


#: the latest base design of the feedforward methods, ``key -> (result, rig after it, wall time)``: the methods of
#: one (plant, seed) run one after the other in a sweep, and share it (a copy; rigs that cannot be copied are not kept)
_BASE_DESIGNS: dict[tuple, tuple] = {}


def _ff_design(task: Task, **recipe_changes) -> Design:
    """``design(rig, recipe=FeedforwardRecipe(...))``, its base design shared by the feedforward methods of a task.

    What the recipe's two halves compute on a deep copy of the rig as it was after the base design is what one
    ``design()`` computes (``tests/test_feedforward.py`` checks the bits).
    """
    import copy
    from dataclasses import replace

    import torch

    from ..plants.suite import PLANTS, make_plant
    from ..recipes import DesignRun

    torch.set_num_threads(1)
    spec = PLANTS[task.plant]
    recipe = replace(feedforward_recipe(task), **recipe_changes)
    key = (task.plant, task.seed, task.budget, repr(recipe.base))
    run = DesignRun(progress=False)
    with run.signals():
        t0 = time.perf_counter()
        if key in _BASE_DESIGNS:
            base, rig, base_time = copy.deepcopy(_BASE_DESIGNS[key])
        else:
            rig = make_plant(task.plant, task.seed)
            base = recipe.base.design(rig, seed=task.seed, trial_duration=spec.duration, run=run)
            base_time = time.perf_counter() - t0
            _BASE_DESIGNS.clear()
            try:
                _BASE_DESIGNS[key] = copy.deepcopy((base, rig, base_time))
            except TypeError:  # e.g. a MuJoCo rig: designed again by the next method
                pass
        t1 = time.perf_counter()
        result = recipe.after_base(rig, base, seed=task.seed, trial_duration=spec.duration, run=run)
    elapsed = base_time + time.perf_counter() - t1  # the base design's own wall time counts for each method using it
    c = result.config
    ff = dict(c.get("feedforward", {}))
    ff.pop("trials", None)
    info = {"pi_start": c["pi_start"], "chosen": next((h["chosen"] for h in c["history"] if "chosen" in h), "round 0"),
            "feedforward": ff, "train_time_s": c["train_time_s"], "history": c["history"]}
    return Design(result.controller, rig_time_s=c["rig_time_s"], design_time_s=elapsed, info=info)


@register_method("anodec_preview", check=_robust_check({}))
def _anodec_preview(task: Task) -> Design:
    """The feedforward recipe with ``kind="preview"`` and ``keep_rule="mean"`` (its default before the families rule):
    a feedforward of the reference window trained on the models."""
    return _ff_design(task, kind="preview", keep_rule="mean")


@register_method("anodec_preview_families", check=_robust_check({}))
def _anodec_preview_families(task: Task) -> Design:
    """``anodec_preview`` with ``keep_rule="families"`` (the feedforward recipe's default, and so ``design(rig)``'s):
    the rig check adds a constant and a step reference, and the preview must be no worse on any family."""
    return _ff_design(task, kind="preview", keep_rule="families")


@register_method("anodec_preview_families_slack", check=_robust_check({}))
def _anodec_preview_families_slack(task: Task) -> Design:
    """``anodec_preview_families`` with ``family_slack=0.05`` (a family may be up to 5 % worse; chosen after the
    families sweep refused previews whose largest family ratio was 1.00 to 1.01): the same rig time."""
    return _ff_design(task, kind="preview", keep_rule="families", family_slack=0.05)


@register_method("anodec_no_window", check=_robust_check({}))
def _anodec_no_window(task: Task) -> Design:
    """Ablation of the recommended recipe: ``horizon=1``, a feedforward of the present reference only (no preview)."""
    return _ff_design(task, kind="preview", keep_rule="families", horizon=1)


@register_method("pi_tuned_anodec_preview_families", check=_robust_check({}))
def _pi_tuned_preview_families(task: Task) -> Design:
    """:func:`anodec.tune_pid` given the rig time of ``anodec_preview_families`` (its fair baseline)."""
    return _tuned_design(task, feedforward_rig_time(task.plant, task.budget, "families"))


@register_method("anodec_ff_always", check=_robust_check({}))
def _anodec_ff_always(task: Task) -> Design:
    """``anodec_ff`` with ``keep_rule="always"``: the feedforward controller whatever its loop trials say (ablation)."""
    return _ff_design(task, kind="plan", keep_rule="always")


@register_method("pi_tuned_anodec_ff", check=_robust_check({}))
def _pi_tuned_ff(task: Task) -> Design:
    """:func:`anodec.tune_pid` given the rig time of ``anodec_ff`` (its fair baseline)."""
    return _tuned_design(task, feedforward_rig_time(task.plant, task.budget))


@register_method("pi_ff", check=_robust_check({}))
def _pi_ff(task: Task) -> Design:
    """The tuned PI plus a lab engineer's feedforward (:class:`~anodec.feedforward.StaticInversePI`), in the rig time
    of ``anodec_preview_families`` (the recommended recipe): :func:`anodec.tune_pid` with that budget less six trials, then
    :func:`~anodec.feedforward.fit_static_inverse` with the tuned PI (two staircase trials), then the PI with and
    without the feedforward on a step and a spline (training references in the staircase's band, never evaluation
    ones): the feedforward is kept if 5 % better on their mean, as the feedforward recipe keeps its own."""
    from ..feedforward import STATIC_LEVELS, fit_static_inverse
    from ..pipeline import run_trial
    from ..plants.suite import PLANTS, make_plant
    from ..recipes._robust_parts import reference_pool
    from ..signals import time_grid
    from ..tuning import tune_pid

    spec = PLANTS[task.plant]
    check_trials = 4
    budget_s = feedforward_rig_time(task.plant, task.budget, "families") - (len(STATIC_LEVELS) + check_trials) * spec.duration
    rig = make_plant(task.plant, task.seed)
    start = time.perf_counter()
    pid = tune_pid(rig, seed=task.seed, budget_s=budget_s)
    r = pid.tuning
    assert r is not None, "tune_pid attaches its TuneResult"
    ff, measured = fit_static_inverse(rig, pid, duration=spec.duration)
    rig_time = r.rig_time_s + measured["rig_time_s"]
    info: dict[str, Any] = {"kp": pid.kp, "ki": pid.ki, "budget_s": budget_s, "rule": r.rule, "static_map": measured}
    kept: Controller = pid
    if ff is not None:
        lo, hi = float(rig.phi_min), float(rig.phi_max)
        n = time_grid(spec.duration, float(rig.dt)).size
        refs = reference_pool(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), n, 3, dt=float(rig.dt), seed=task.seed ^ 0x7069_6666)[1:]
        pi_rmse = [run_trial(rig, controller=pid, reference=ref).rmse_deg for ref in refs]
        ff_rmse = [run_trial(rig, controller=ff, reference=ref).rmse_deg for ref in refs]
        rig_time += 2 * len(refs) * n * float(rig.dt)
        info.update(check_pi_rmse_deg=pi_rmse, check_ff_rmse_deg=ff_rmse)
        if np.mean(ff_rmse) < 0.95 * np.mean(pi_rmse):
            kept = ff
    info["feedforward"] = kept is not pid
    return Design(kept, rig_time_s=rig_time, design_time_s=time.perf_counter() - start, info=info)
