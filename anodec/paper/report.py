"""Generated blocks of the README and ``docs/results.md``: every number there comes from a file a command wrote.

The documents (:data:`DOCUMENTS`: ``README.md``, ``docs/results.md``) hold blocks between
``<!-- BEGIN name -->`` and ``<!-- END name -->``; a block may appear in more than one of them
(the README keeps the headline, ``docs/results.md`` the full tables) and every block appears in at
least one. :func:`update_readme` rewrites them from the committed results
(``python -m anodec.paper.report``; ``make reproduce`` calls it at the end), and
:func:`stale_blocks` tells which differ (a test checks that none does).

| block | source | written by |
|---|---|---|
| ``table1`` | ``figures/table1.md`` | ``notebooks/06_table1.ipynb`` |
| ``headline`` | ``figures/headline.json`` | ``notebooks/06_table1.ipynb`` |
| ``model-fit`` | ``figures/model_fit_setup{1,2}.csv`` | ``notebooks/02_model_learning.ipynb`` |
| ``model-check`` | ``figures/model_closed_loop_setup{1,2}.csv`` | ``notebooks/03_controller_learning.ipynb`` |
| ``disturbances`` | ``figures/disturbances_setup{1,2}.csv`` | ``notebooks/05_disturbances.ipynb`` |
| ``more-probing`` | ``figures/more_probing_setup{1,2}.csv`` | ``notebooks/07_more_probing_data.ipynb`` |
| ``default-recipe`` | ``figures/default_recipe_table1.md`` | ``notebooks/08_default_recipe.ipynb`` |
| ``preview-recipe`` | ``figures/preview_recipe_table1.md`` | ``notebooks/09_preview_recipe.ipynb`` |
| ``robust-scoreboard`` | ``benchmarks/robust/summary.md`` | ``python benchmarks/robust_report.py`` |
| ``timings`` | ``figures/reproduce_timings.json`` | ``python -m anodec reproduce`` |
| ``calibration`` | ``docs/twin.md`` | ``python -m anodec.paper.calibration --calibration-table`` |
| ``benchmark`` | ``benchmarks/results.md`` | ``python benchmarks/train_speed.py --markdown benchmarks/results.md`` |
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Callable, Sequence

from .._io import atomic_write, replace_block
from .artefacts import artefact
from .paths import repo_root

__all__ = ["README", "RESULTS", "DOCUMENTS", "BLOCKS", "render_blocks", "replace_block", "update_readme", "stale_blocks", "main"]

# README (``<root>/README.md``), RESULTS (``<root>/docs/results.md``), DOCUMENTS (both) and FIGURES (``<root>/figures``)
# are resolved when read, not at import.
README: Path
RESULTS: Path
DOCUMENTS: tuple[Path, ...]
FIGURES: Path


def __getattr__(name: str):
    if name == "README":
        return repo_root() / "README.md"
    if name == "RESULTS":
        return repo_root() / "docs" / "results.md"
    if name == "DOCUMENTS":
        return (repo_root() / "README.md", repo_root() / "docs" / "results.md")
    if name == "FIGURES":
        return repo_root() / "figures"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _read(path: Path) -> str:
    if not path.exists():
        return f"*(missing: `{path.relative_to(repo_root())}`; run the command that writes it)*\n"
    return path.read_text()


def _table1() -> str:
    return _read(repo_root() / "figures" / artefact("table1_markdown"))


def _headline() -> str:
    path = repo_root() / "figures" / artefact("headline")
    if not path.exists():
        return _read(path)
    data = json.loads(path.read_text())
    lines = ["| references | ANODEC beats PI | mean RMSE PI | mean RMSE ANODEC | mean RMSE reduction |", "|---|---|---|---|---|"]
    names = {"all": "both setups", "setup1": "Setup 1", "setup2": "Setup 2"}
    for key in ("setup1", "setup2", "all"):
        if key in data:
            h = data[key]
            lines.append(f"| {names[key]} ({h['n']}) | {h['anodec_wins']} of {h['n']} | {h['mean_rmse_pid']:.2f}° | {h['mean_rmse_anodec']:.2f}° | {h['mean_reduction_pct']:.1f} % |")
    return "\n".join(lines) + "\n"


def _csv_rows(path: Path) -> list[dict]:
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _model_fit() -> str:
    lines = ["| setup | training trials RMSE (mean) | validation trial RMSE |", "|---|---|---|"]
    for setup in (1, 2):
        path = repo_root() / "figures" / artefact("model_fit", setup)
        if not path.exists():
            return _read(path)
        rows = _csv_rows(path)
        train = [float(r["rmse_deg"]) for r in rows if r["role"] == "training"]
        val = [float(r["rmse_deg"]) for r in rows if r["role"] == "validation"]
        lines.append(f"| {setup} | {sum(train) / len(train):.2f}° | {val[0]:.2f}° |")
    return "\n".join(lines) + "\n"


def _model_check() -> str:
    lines = ["| setup | reference [rad] | PI on the model | PI on the twin | final angle, model | final angle, twin |", "|---|---|---|---|---|---|"]
    for setup in (1, 2):
        path = repo_root() / "figures" / artefact("model_check", setup)
        if not path.exists():
            return _read(path)
        for r in _csv_rows(path):
            lines.append(f"| {setup} | {float(r['reference']):+.2f} | {float(r['pid_rmse_model']):.1f}° | {float(r['pid_rmse_twin']):.1f}° | {float(r['final_model']):+.2f} | {float(r['final_twin']):+.2f} |")
    return "\n".join(lines) + "\n"


def _more_probing() -> str:
    lines = ["| setup | probing trials | references | PI | ANODEC | ANODEC with 6 trials | ANODEC beats PI | model-check gap | validation RMSE |", "|---|---|---|---|---|---|---|---|---|"]
    for setup in (1, 2):
        path = repo_root() / "figures" / artefact("more_probing", setup)
        if not path.exists():
            return _read(path)
        for r in _csv_rows(path):
            six = f"{float(r['anodec_rmse_6_trials']):.2f}°" if r.get("anodec_rmse_6_trials") else "–"
            lines.append(f"| {setup} | {r['n_trials']} | {r['references']} | {float(r['pid_rmse']):.2f}° | {float(r['anodec_rmse']):.2f}° | {six} | {r['anodec_wins']} | {float(r['model_check_gap_deg']):.2f}° | {float(r['validation_rmse_deg']):.2f}° |")
    return "\n".join(lines) + "\n"


def _disturbances() -> str:
    lines = ["| setup | trial | disturbance | start [s] | peak deviation | error before the next one |", "|---|---|---|---|---|---|"]
    for setup in (1, 2):
        path = repo_root() / "figures" / artefact("disturbances", setup)
        if not path.exists():
            return _read(path)
        for r in _csv_rows(path):
            lines.append(f"| {setup} | {r['trial']} | {int(r['disturbance']) + 1} | {float(r['t_start']):.2f} | {float(r['peak_deviation_deg']):.1f}° | {float(r['error_after_deg']):.1f}° |")
    return "\n".join(lines) + "\n"


def _default_recipe() -> str:
    return _read(repo_root() / "figures" / artefact("default_recipe_table"))


def _preview_recipe() -> str:
    return _read(repo_root() / "figures" / artefact("preview_recipe_table"))


def _robust_scoreboard() -> str:
    text = _read(repo_root() / "benchmarks" / "robust" / "summary.md")
    return text.split("\n", 2)[2] if text.startswith("# ") else text  # without its title


def _timings() -> str:
    path = repo_root() / "figures" / artefact("timings")
    if not path.exists():
        return _read(path)
    t = json.loads(path.read_text())
    lines = ["| step | Setup 1 [s] | Setup 2 [s] |", "|---|---|---|"]
    for name in t.get("setup1", {}):
        lines.append(f"| `{name}` | {t['setup1'].get(name, '–')} | {t.get('setup2', {}).get(name, '–')} |")
    lines.append(f"\nTotal wall time of `make reproduce` (both setups in parallel, then Table I): **{t['total_s'] / 60:.1f} min**"
                 + (f" on {t['machine']}" if "machine" in t else "") + (" with `FORCE=1` (cache emptied first, all training included)" if t.get("forced") else " (cached weights reused where config and data matched)") + ".")
    return "\n".join(lines) + "\n"


def _calibration() -> str:
    text = (repo_root() / "docs" / "twin.md").read_text()
    match = re.search(r"<!-- BEGIN calibration -->\n(.*?)<!-- END calibration -->", text, re.S)
    return match.group(1) if match else "*(no calibration block in docs/twin.md)*\n"


def _benchmark() -> str:
    return _read(repo_root() / "benchmarks" / "results.md")


BLOCKS: dict[str, Callable[[], str]] = {
    "table1": _table1,
    "headline": _headline,
    "model-fit": _model_fit,
    "model-check": _model_check,
    "disturbances": _disturbances,
    "more-probing": _more_probing,
    "default-recipe": _default_recipe,
    "preview-recipe": _preview_recipe,
    "robust-scoreboard": _robust_scoreboard,
    "timings": _timings,
    "calibration": _calibration,
    "benchmark": _benchmark,
}


def render_blocks() -> dict[str, str]:
    """The current text of every generated block."""
    return {name: fn() for name, fn in BLOCKS.items()}


def _documents(paths: Sequence[Path] | Path | None) -> list[Path]:
    if paths is None:
        return [repo_root() / "README.md", repo_root() / "docs" / "results.md"]
    return [paths] if isinstance(paths, Path) else list(paths)


def _has_block(text: str, name: str) -> bool:
    return f"<!-- BEGIN {name} -->\n" in text and f"<!-- END {name} -->" in text


def _rewritten(paths: Sequence[Path] | Path | None) -> list[tuple[Path, str, str, list[str]]]:
    """For each document: its path, its text, its text with every block it holds rewritten, and the changed names.

    Raises
    ------
    ValueError
        If a block of :data:`BLOCKS` is in none of the documents (the message names the block and the files).
    """
    docs = _documents(paths)
    bodies = render_blocks()
    out, found = [], set()
    for path in docs:
        text = path.read_text()
        new, changed = text, []
        for name, body in bodies.items():
            if not _has_block(new, name):
                continue
            found.add(name)
            replaced = replace_block(new, name, body, where=str(path))
            if replaced != new:
                changed.append(name)
            new = replaced
        out.append((path, text, new, changed))
    missing = [name for name in bodies if name not in found]
    if missing:
        raise ValueError(f"generated block(s) {', '.join(missing)} in none of {', '.join(str(p) for p in docs)}: "
                         "each needs <!-- BEGIN name --> ... <!-- END name --> in one of them")
    return out


def update_readme(path: Sequence[Path] | Path | None = None) -> list[str]:
    """Rewrite every generated block of the README and ``docs/results.md`` (or ``path``); return the names that changed."""
    changed: list[str] = []
    for doc, text, new, names in _rewritten(path):
        if new != text:
            atomic_write(doc, new.encode(), overwrite=True)
        changed += [n for n in names if n not in changed]
    return changed


def stale_blocks(path: Sequence[Path] | Path | None = None) -> list[str]:
    """Names of generated blocks, in the README and ``docs/results.md`` (or ``path``), that differ from :func:`render_blocks`."""
    stale: list[str] = []
    for _doc, _text, _new, names in _rewritten(path):
        stale += [n for n in names if n not in stale]
    return stale


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m anodec.paper.report [--check]``."""
    parser = argparse.ArgumentParser(prog="python -m anodec.paper.report", description="Rewrite the generated blocks of README.md and docs/results.md.")
    parser.add_argument("--check", action="store_true", help="only list stale blocks; exit 1 if any")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_blocks()
        print("stale blocks: " + (", ".join(stale) if stale else "none"))
        return 1 if stale else 0
    changed = update_readme()
    print("updated blocks: " + (", ".join(changed) if changed else "none"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
