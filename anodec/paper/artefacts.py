"""File names of every artefact the notebooks write and the report reads: one table.

Figures are saved as ``<name>.pdf`` and ``<name>.png`` (no suffix here); tables
carry their suffix. ``{setup}`` is filled in by :func:`artefact`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ARTEFACTS", "artefact", "artefact_path"]

#: artefact key -> file name (template), with the notebook that writes it
ARTEFACTS: dict[str, str] = {
    "probing_figure": "fig3_setup{setup}_probing_data",  # 01_data
    "model_loss_figure": "model_loss_setup{setup}",  # 02_model_learning
    "model_fit_figure": "model_fit_setup{setup}",  # 02_model_learning
    "model_fit": "model_fit_setup{setup}.csv",  # 02_model_learning
    "controller_loss_figure": "controller_loss_setup{setup}",  # 03_controller_learning
    "model_check": "model_closed_loop_setup{setup}.csv",  # 03_controller_learning
    "rmse": "rmse_setup{setup}.csv",  # 04_evaluation
    "examples_figure": "fig5_setup{setup}_examples",  # 04_evaluation
    "disturbances_figure": "fig6_setup{setup}_disturbances",  # 05_disturbances
    "disturbances": "disturbances_setup{setup}.csv",  # 05_disturbances
    "rmse_per_reference": "rmse_per_reference.csv",  # 06_table1
    "table1": "table1.csv",  # 06_table1
    "table1_markdown": "table1.md",  # 06_table1
    "headline": "headline.json",  # 06_table1
    "more_probing": "more_probing_setup{setup}.csv",  # 07_more_probing_data
    "default_recipe_per_reference": "default_recipe_per_reference.csv",  # 08_default_recipe
    "default_recipe_table": "default_recipe_table1.md",  # 08_default_recipe
    "default_recipe_figure": "fig5_setup{setup}_default_recipe",  # 08_default_recipe
    "default_recipe_ensemble_figure": "ensemble_fit_setup{setup}",  # 08_default_recipe
    "preview_recipe_per_reference": "preview_recipe_per_reference.csv",  # 09_preview_recipe
    "preview_recipe_table": "preview_recipe_table1.md",  # 09_preview_recipe
    "preview_recipe_figure": "fig5_setup{setup}_preview_recipe",  # 09_preview_recipe
    "preview_split_figure": "preview_split_setup{setup}",  # 09_preview_recipe
    "timings": "reproduce_timings.json",  # python -m anodec reproduce
}


def artefact(name: str, setup: int | None = None) -> str:
    """The file name of artefact ``name`` (for ``setup`` where it is per setup).

    Raises
    ------
    KeyError
        If ``name`` is not in :data:`ARTEFACTS`.
    ValueError
        If the artefact is per setup and ``setup`` is missing.
    """
    if name not in ARTEFACTS:
        raise KeyError(f"unknown artefact {name!r}; known: {sorted(ARTEFACTS)}")
    template = ARTEFACTS[name]
    if "{setup}" in template:
        if setup is None:
            raise ValueError(f"artefact {name!r} is per setup ({template}); give setup=1 or 2")
        return template.format(setup=int(setup))
    return template


def artefact_path(folder: str | Path, name: str, setup: int | None = None) -> Path:
    """``folder / artefact(name, setup)``."""
    return Path(folder) / artefact(name, setup)
