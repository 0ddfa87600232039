"""The control-quality scoreboard: ``python -m anodec.bench``.

Every plant of :mod:`anodec.plants.suite` x seed x method (:data:`METHODS`)
is designed or tuned and evaluated on the plant's evaluation references; see
:func:`run_sweep` and ``docs/plants.md``.
"""

from .methods import METHODS, PAPER_BUDGET, QUICK_BUDGET, Budget, Design, Task, anodec_rig_time, register_method
from .report import summary_markdown, tuner_vs_oracle_markdown, write_readme_block, write_summary
from .runner import load_results, run_sweep, run_task

__all__ = [
    "METHODS",
    "PAPER_BUDGET",
    "QUICK_BUDGET",
    "Budget",
    "Design",
    "Task",
    "anodec_rig_time",
    "register_method",
    "run_sweep",
    "run_task",
    "load_results",
    "summary_markdown",
    "tuner_vs_oracle_markdown",
    "write_summary",
    "write_readme_block",
]
