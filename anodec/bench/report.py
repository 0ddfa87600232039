"""Scoreboard summaries: markdown tables, the figure, and the README block."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from .runner import load_results, run_log

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["per_task", "summary_markdown", "scoreboard_text", "tuner_vs_oracle_markdown", "plot", "write_summary",
           "render_readme_block", "readme_block_is_current", "write_readme_block", "is_quick", "SUMMARY_MD", "FIGURE",
           "HEADLINE_METHODS"]

SUMMARY_MD = "control_quality.md"
FIGURE = "control_quality.png"
BASELINE = "pi_tuned"
README_BEGIN = "<!-- BEGIN control-quality -->"
README_END = "<!-- END control-quality -->"
#: the methods of the terminal table :func:`scoreboard_text` shows by default
HEADLINE_METHODS = ("pi_paper", "pi_tuned", "pi_oracle", "anodec_paper", "anodec_robust", "pi_tuned_robust")
QUICK_NOTE = "Quick budget (`--quick`): tiny step counts and grids, a smoke test; the numbers say nothing about the methods."


def _order(values, preferred):
    values = list(dict.fromkeys(values))
    return [v for v in preferred if v in values] + sorted(v for v in values if v not in preferred)


def per_task(quality):
    """Mean RMSE over the references of each (plant, seed, method)."""
    return quality.groupby(["plant", "seed", "method"], sort=False)["rmse"].mean().rename("mean_rmse").reset_index()


def _mean(values) -> str:
    """``f"{mean:.1f}"`` of the finite values, ``-`` when there are none (every task failed or did not apply)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return f"{v.mean():.1f}" if v.size else "-"


def _empty_cell(statuses) -> str:
    """The cell of a (plant, method) without results: ``failed``, ``n/a`` or blank (not run)."""
    bad = [s for s in statuses if s != "ok"]
    return "failed" if any(s.startswith("failed") for s in bad) else ("n/a" if bad else "")


def _methods_plants(quality, designs):
    from ..plants.suite import PLANTS
    from .methods import METHODS

    methods = _order(designs.method, list(METHODS))
    plants = _order(designs.plant, list(PLANTS))
    return methods, plants


def summary_markdown(out: str | Path) -> str:
    """The scoreboard tables of a sweep folder, as markdown.

    Per plant and method: mean RMSE over the references (deg), mean ± std over
    seeds, the change against ``pi_tuned`` (mean over seeds of the per-seed
    means), wins per reference against ``pi_tuned`` (a reference is won when
    the method's RMSE averaged over seeds is lower), and failed/n-a cells.
    """
    quality, designs = load_results(out)
    if designs.empty:
        return "_no results yet_\n"
    methods, plants = _methods_plants(quality, designs)
    pt = per_task(quality) if len(quality) else None
    status = {(p, int(s), m): str(st) for p, s, m, st in zip(designs["plant"], designs["seed"], designs["method"], designs["status"])}
    lines = ["Mean tracking RMSE over each plant's evaluation references (deg), mean ± std over seeds; "
             f"in brackets: change against `{BASELINE}` and references won against it.", "",
             "| plant | " + " | ".join(f"`{m}`" for m in methods) + " |", "|---|" + "---|" * len(methods)]
    # pandas types a groupby column as DataFrame or Series: it is the one "rmse" Series here
    per_ref = cast("pd.Series", quality.groupby(["plant", "method", "references", "index"])["rmse"].mean()) if len(quality) else None
    notes = []
    for plant in plants:
        cells = []
        base = None
        if pt is not None:
            b = pt[(pt.plant == plant) & (pt.method == BASELINE)].mean_rmse
            base = float(b.mean()) if len(b) else None
        for m in methods:
            keys = [k for k in status if k[0] == plant and k[2] == m]
            vals = pt[(pt.plant == plant) & (pt.method == m)].mean_rmse.to_numpy() if pt is not None else np.array([])
            if len(vals) == 0:
                cell = _empty_cell(status[k] for k in keys)
            else:
                cell = f"{vals.mean():.2f} ± {vals.std():.2f}"
                if m != BASELINE and base:
                    assert per_ref is not None  # vals came from quality rows
                    change = 100.0 * (vals.mean() / base - 1.0)
                    a, bref = per_ref.loc[(plant, m)], per_ref.loc[(plant, BASELINE)]
                    common = a.index.intersection(bref.index)
                    wins = int((a.loc[common] < bref.loc[common]).sum())
                    cell += f" ({change:+.0f} %, {wins}/{len(common)})"
                if len(vals) < len(keys):
                    cell += f" [{len(keys) - len(vals)} failed]"
            cells.append(cell)
            for k in keys:
                if status[k] != "ok" and not status[k].startswith("n/a"):
                    notes.append(f"- {k[0]}, seed {k[1]}, `{k[2]}`: {status[k]}")
        lines.append(f"| {plant} | " + " | ".join(cells) + " |")
    seeds = sorted(int(s) for s in designs.seed.unique())
    lines += ["", f"Seeds: {', '.join(map(str, seeds))}. References per plant: "
              f"{int(cast('pd.Series', quality.groupby(['plant', 'seed', 'method']).size()).max()) if len(quality) else 0}."]
    if notes:
        lines += ["", "Failed cells:", ""] + notes
    # design cost
    lines += ["", "Design cost per method (mean over plants and seeds): wall time of the design on one core, and rig time used.", "",
              "| method | design time s | rig time s |", "|---|---|---|"]
    for m in methods:
        d = designs[designs.method == m]
        lines.append(f"| `{m}` | {_mean(d.design_time_s)} | {_mean(d.rig_time_s)} |")
    return "\n".join(lines) + "\n"


def scoreboard_text(out: str | Path, methods=HEADLINE_METHODS) -> str:
    """The scoreboard of a sweep folder as a plain-text table for a terminal: one row per method, one column per plant.

    Each cell: mean RMSE over the references (deg), averaged over seeds (``n/a``: the method does not
    apply or cannot run at the budget; ``failed``: see ``OUT/control_quality.md``; a ``*`` marks a cell
    where some seeds failed). ``methods``: the rows, those with results in ``out`` (None: all of them).
    """
    quality, designs = load_results(out)
    if designs.empty:
        return "no results yet\n"
    all_methods, plants = _methods_plants(quality, designs)
    rows = [m for m in all_methods if methods is None or m in methods]
    pt = per_task(quality)
    status: dict[tuple[str, str], list[str]] = {}
    for p, m, st in zip(designs["plant"], designs["method"], designs["status"]):
        status.setdefault((p, m), []).append(str(st))
    table = [["method", *plants]]
    for m in rows:
        cells = [m]
        for plant in plants:
            vals = pt[(pt.plant == plant) & (pt.method == m)].mean_rmse.to_numpy()
            sts = status.get((plant, m), [])
            cells.append(f"{vals.mean():.2f}" + ("*" if len(vals) < len(sts) else "") if len(vals) else _empty_cell(sts) or "-")
        table.append(cells)
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip() for r in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    head = "Mean tracking RMSE (deg) over each plant's evaluation references, averaged over seeds; n/a: does not apply."
    if len(rows) < len(all_methods):
        head += f"\n{len(rows)} of {len(all_methods)} methods shown (--full-table: all)."
    if is_quick(out):
        head += "\n" + QUICK_NOTE.replace("`", "")
    return head + "\n\n" + "\n".join(lines) + "\n"


def is_quick(out: str | Path) -> bool:
    """Whether the results in ``out`` were produced at the ``--quick`` budget (:data:`~anodec.bench.methods.QUICK_BUDGET`)."""
    from dataclasses import asdict

    from .methods import QUICK_BUDGET

    runs = run_log(out)
    return bool(runs) and all(r.get("budget") == asdict(QUICK_BUDGET) for r in runs if "budget" in r)


def tuner_vs_oracle_markdown(out: str | Path) -> str:
    """Per plant: ``pi_tuned`` against ``pi_oracle`` (mean over seeds), with their gains."""
    quality, designs = load_results(out)
    if quality.empty:
        return "_no results yet_\n"
    pt = per_task(quality)
    _, plants = _methods_plants(quality, designs)
    gains = {}
    for p, s, m, raw in zip(designs["plant"], designs["seed"], designs["method"], designs["info"]):
        try:
            info = json.loads(raw)
        except (TypeError, ValueError):
            info = {}
        gains[(p, int(s), m)] = info
    lines = ["| plant | `pi_tuned` deg | `pi_oracle` deg | tuned / oracle | tuned kp, ki (seed 0) | oracle kp, ki (seed 0) | tuner trials stopped at a limit |",
             "|---|---|---|---|---|---|---|"]
    for plant in plants:
        t = pt[(pt.plant == plant) & (pt.method == "pi_tuned")].mean_rmse
        o = pt[(pt.plant == plant) & (pt.method == "pi_oracle")].mean_rmse
        if not len(t) or not len(o):
            continue
        seeds = sorted(int(s) for s in designs[designs.plant == plant].seed.unique())
        gt = gains.get((plant, seeds[0], "pi_tuned"), {})
        go = gains.get((plant, seeds[0], "pi_oracle"), {})
        aborted = sum(int(gains.get((plant, s, "pi_tuned"), {}).get("aborted", 0)) for s in seeds)
        trials = sum(int(gains.get((plant, s, "pi_tuned"), {}).get("trials", 0)) for s in seeds)
        lines.append(f"| {plant} | {t.mean():.2f} ± {t.std(ddof=0):.2f} | {o.mean():.2f} ± {o.std(ddof=0):.2f} | {t.mean() / o.mean():.2f} | "
                     f"{gt.get('kp', math.nan):.3g}, {gt.get('ki', math.nan):.3g} | {go.get('kp', math.nan):.3g}, {go.get('ki', math.nan):.3g} | "
                     f"{aborted} of {trials} |")
    return "\n".join(lines) + "\n"


def plot(out: str | Path, path: str | Path | None = None) -> Path:
    """Per plant, each method's mean RMSE per seed (dots) and over seeds (bar); writes ``OUT/control_quality.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    quality, designs = load_results(out)
    path = Path(path) if path else Path(out) / FIGURE
    methods, plants = _methods_plants(quality, designs)
    pt = per_task(quality) if len(quality) else None
    ncol = min(4, max(1, len(plants)))
    nrow = math.ceil(len(plants) / ncol) if plants else 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, plant in zip(axes.ravel(), plants):
        for i, m in enumerate(methods):
            vals = pt[(pt.plant == plant) & (pt.method == m)].mean_rmse.to_numpy() if pt is not None else np.array([])
            if len(vals):
                ax.bar(i, vals.mean(), color=colors[i % len(colors)], alpha=0.35)
                ax.plot(np.full(len(vals), i) + np.linspace(-0.15, 0.15, len(vals)), vals, "o", ms=3.5, color=colors[i % len(colors)])
            else:
                ax.text(i, 0, "n/a", ha="center", va="bottom", fontsize=7)
        ax.set_title(plant, fontsize=9)
        ax.set_xticks(range(len(methods)))
        ax.set_xticklabels(methods, rotation=35, ha="right", fontsize=7)
        ax.tick_params(axis="y", labelsize=7)
        ax.set_ylabel("RMSE (deg)", fontsize=7)
    for ax in axes.ravel()[len(plants):]:
        ax.set_visible(False)
    fig.suptitle("Mean RMSE over the evaluation references; dots: seeds, bars: mean", fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _provenance(out: Path) -> str:
    runs = run_log(out)
    if not runs:
        return ""
    _, designs = load_results(out)
    total = float(np.nansum(designs.design_time_s.to_numpy(float)) + np.nansum(designs.eval_time_s.to_numpy(float)))
    ends = [r for r in runs if r.get("event", "end") == "end"]
    wall = sum(r.get("wall_s", 0.0) for r in ends)
    budgets = list(dict.fromkeys(json.dumps(r["budget"], sort_keys=True) for r in runs if "budget" in r))
    cmds = list(dict.fromkeys(r.get("command", "") for r in runs if r.get("command")))
    lines = [f"Produced by `{'`, `'.join(cmds) or 'python -m anodec.bench'}` ({len(ends)} completed invocation(s) of it; "
             f"interrupted ones resume); compute: {total / 60:.1f} min of single-threaded task time (design plus evaluation wall time, "
             f"summed over the {len(designs)} tasks), {wall / 60:.1f} min wall in the completed invocations."]
    for b in budgets:
        b = json.loads(b)
        lines.append(f"Budget: ANODEC {b['model_steps']:,} model + {b['controller_steps']:,} controller steps, {b['n_trials']} probing trials; "
                     f"oracle grid {b['oracle_grid']} x {b['oracle_grid']} + {b['oracle_refine']} refinement rounds; "
                     f"references per plant: {b['n_references'] or 16}.")
    left_out = {what: why for r in runs for what, why in r.get("left_out", {}).items()}
    if left_out:
        lines.append("Left out: " + "; ".join(f"{what} ({why})" for what, why in left_out.items()) + ".")
    if is_quick(out):
        lines.append(QUICK_NOTE)
    return " ".join(lines)


def write_summary(out: str | Path) -> Path:
    """Write ``OUT/control_quality.md`` (scoreboard, tuner vs oracle, provenance) and the figure."""
    out = Path(out)
    text = ("# Control-quality scoreboard\n\n" + _provenance(out) + "\n\n" + summary_markdown(out)
            + "\n## Tuner against the oracle PI\n\n" + tuner_vs_oracle_markdown(out)
            + f"\n![scoreboard]({FIGURE})\n")
    path = out / SUMMARY_MD
    fd, tmp = tempfile.mkstemp(dir=out, prefix=".summary")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    plot(out)
    return path


def render_readme_block(out: str | Path, readme: str | Path) -> str:
    """The body of the README's control-quality block for the results in ``out`` (figure path relative to ``readme``)."""
    out, readme = Path(out), Path(readme)
    rel = Path(os.path.relpath(out, readme.parent)).as_posix()
    return (f"{_provenance(out)}\n\n{summary_markdown(out)}\nTuner against the oracle PI:\n\n"
            f"{tuner_vs_oracle_markdown(out)}\n![control-quality scoreboard]({rel}/{FIGURE})\n")


def _split(text: str, readme: Path) -> tuple[str, str]:
    if README_BEGIN not in text or README_END not in text:
        raise ValueError(f"{readme}: needs the markers {README_BEGIN!r} and {README_END!r}")
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return head, tail


def readme_block_is_current(out: str | Path, readme: str | Path) -> bool:
    """Whether ``readme``'s control-quality block is what :func:`render_readme_block` gives for ``out``."""
    readme = Path(readme)
    text = readme.read_text()
    head, tail = _split(text, readme)
    return text == f"{head}{README_BEGIN}\n{render_readme_block(out, readme)}{README_END}{tail}"


def write_readme_block(out: str | Path, readme: str | Path) -> None:
    """Replace the text between the control-quality markers of ``readme`` with the scoreboard of ``out``."""
    readme = Path(readme)
    text = readme.read_text()
    head, tail = _split(text, readme)
    new = f"{head}{README_BEGIN}\n{render_readme_block(out, readme)}{README_END}{tail}"
    fd, tmp = tempfile.mkstemp(dir=readme.parent, prefix=".readme")
    with os.fdopen(fd, "w") as f:
        f.write(new)
    os.chmod(tmp, 0o644)
    os.replace(tmp, readme)
