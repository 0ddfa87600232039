"""What every design recipe shares: the :class:`Recipe` protocol and one run's services (:class:`DesignRun`).

A recipe is an options value with one method, ``design(rig, *, seed, trial_duration, run)``, that designs a
controller for ``rig`` and returns a :class:`~anodec.pipeline.DesignResult`. What is the same for every
recipe lives here, once: the progress switch, what Ctrl-C or SIGTERM does (``on_interrupt``), the stage a
design is in (named in :class:`~anodec.pipeline.DesignInterrupted`), and ``record_to`` (every rig trial
the recipe runs saved as an :mod:`anodec.data` recording as soon as it ends).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Protocol, runtime_checkable

from ..pipeline import DesignInterrupted, DesignResult, Trial, run_trial
from ..protocols import Rig

__all__ = ["Recipe", "DesignRun", "ON_INTERRUPT", "hold_still_rmse_deg", "check_hold_still"]

#: what an interrupted design does: raise :class:`~anodec.pipeline.DesignInterrupted`, or keep the best so far and return
ON_INTERRUPT = ("raise", "continue")


def hold_still_rmse_deg(trial: Trial) -> float:
    """RMSE (deg) of holding the angle ``trial`` started at, on its reference: what a controller must beat."""
    import numpy as np

    assert trial.reference is not None
    return float(np.degrees(np.sqrt(np.mean((trial.reference - trial.phi[0]) ** 2))))


def check_hold_still(config: dict, rmses: Any, holds: Any, where: str) -> None:
    """Record the kept controller's mean RMSE beside holding still's in ``config["hold_still"]``, and warn
    (:class:`~anodec.errors.PoorDesignWarning`) if it is not below it. ``where`` says on what it was measured."""
    import warnings

    import numpy as np

    from ..errors import PoorDesignWarning

    rmse, hold = float(np.mean(rmses)), float(np.mean(holds))
    config["hold_still"] = {"controller_rmse_deg": rmse, "hold_still_rmse_deg": hold, "where": where, "better": rmse < hold}
    if not rmse < hold:
        warnings.warn(f"design: the controller returned tracks no better than holding the start angle, {where}: "
                      f"RMSE {rmse:.4g} deg against {hold:.4g} deg", PoorDesignWarning, stacklevel=4)


@runtime_checkable
class Recipe(Protocol):
    """A design recipe: options as a value, and one method that designs from a rig.

    Implementations: :class:`~anodec.recipes.PaperRecipe` (``"paper"``) and
    :class:`~anodec.recipes.RobustRecipe` (``"pi-loop"``, alias ``"robust"``). A third recipe
    implements ``name`` and ``design`` and is passed to :func:`anodec.design` as a value.
    """

    name: str

    def design(self, rig: Rig, *, seed: int, trial_duration: float, run: "DesignRun") -> DesignResult:
        """Design a controller for ``rig`` (``run`` carries progress, interrupts and recording)."""
        ...


@dataclass
class DesignRun:
    """One design's shared services, made by :func:`anodec.design` and handed to the recipe.

    Attributes
    ----------
    progress : bool
        Show progress bars.
    on_interrupt : {"raise", "continue"}
        What Ctrl-C or SIGTERM does: raise :class:`~anodec.pipeline.DesignInterrupted` with what was done so far
        attached, or keep the best result so far and return it (``config["interrupted"]`` names the stage).
    record_to : pathlib.Path or None
        Folder where every rig trial is saved as a recording as soon as it ends.
    stage : str
        The stage the design is in (set by the recipe; named in the interruption).
    signal_name : str
        ``"SIGINT"`` or ``"SIGTERM"``: what interrupted the design.
    recordings : list of pathlib.Path
        The recordings written so far.
    """

    progress: bool = True
    on_interrupt: str = "raise"
    record_to: Path | None = None
    stage: str = "starting"
    signal_name: str = "SIGINT"
    recordings: list = field(default_factory=list)
    _count: int = 0

    def __post_init__(self) -> None:
        if self.on_interrupt not in ON_INTERRUPT:
            raise ValueError(f"on_interrupt must be 'raise' or 'continue', got {self.on_interrupt!r}")
        if self.record_to is not None:
            folder = Path(self.record_to)
            folder.mkdir(parents=True, exist_ok=True)
            taken = sorted(p.name for pattern in ("probe_*", "trial_*") for p in folder.glob(pattern) if p.suffix in (".csv", ".json"))
            if taken:
                raise FileExistsError(f"{folder}: already holds recordings {taken[:3]}...; give an empty folder "
                                      "(nothing is overwritten)")
            self.record_to = folder

    def interrupted(self, **kept: Any) -> DesignInterrupted:
        """The :class:`~anodec.pipeline.DesignInterrupted` of the current stage, with ``kept`` attached."""
        kept.setdefault("recordings", self.recordings)
        return DesignInterrupted(self.stage, self.signal_name, **kept)

    def save(self, name: str, recording) -> Path | None:
        """Save ``recording`` as ``record_to/name`` (nothing without ``record_to``); return its path."""
        if self.record_to is None:
            return None
        from ..data import save_recording

        path = save_recording(self.record_to / name, recording)
        self.recordings.append(path)
        return path

    def trial(self, rig: Rig, u=None, *, controller=None, reference=None, label: str = "", seed: int | None = None) -> Trial:
        """:func:`~anodec.pipeline.run_trial`, and with ``record_to`` its recording ``trial_NN`` (``label`` in its metadata)."""
        trial = run_trial(rig, u, controller=controller, reference=reference)
        if self.record_to is not None:
            self.save(f"trial_{self._count:02d}", _recording(rig, trial, seed, stage=self.stage, label=label))
        self._count += 1
        return trial

    @contextmanager
    def signals(self) -> Iterator["DesignRun"]:
        """While the design runs in the main thread, SIGTERM interrupts it like Ctrl-C (and is named so)."""
        previous = None
        if threading.current_thread() is threading.main_thread():
            def _on_sigterm(signum, frame):  # noqa: ARG001
                self.signal_name = "SIGTERM"
                raise KeyboardInterrupt("SIGTERM")

            previous = signal.signal(signal.SIGTERM, _on_sigterm)
        try:
            yield self
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)


def _recording(rig, trial: Trial, seed: int | None, **meta: Any):
    """``trial`` as a recording of this design (:meth:`~anodec.pipeline.Trial.to_recording`, the design's seed)."""
    meta = {"phi_margin": float(rig.phi_max) - float(rig.phi_min), "written_by": "anodec.design", **meta}
    return trial.to_recording(rig, source=_source(rig), setup=getattr(rig, "setup", None) or 0, seed=seed, **meta)


def _source(rig) -> str:
    """``"rig"`` for the UDP driver (a real plant), else the plant's class name."""
    from ..protocols import is_hardware_rig

    return "rig" if is_hardware_rig(rig) else type(rig).__name__
