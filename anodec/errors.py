"""Every exception and warning of the library's core, in one place (re-exported where they were defined before).

=============================  ====================================================================================
:class:`RigError`              a rig value or a controller output that must not be used (:func:`anodec.run_trial`)
:class:`DesignInterrupted`     Ctrl-C or SIGTERM during :func:`anodec.design`, with what was done so far
:class:`RecordingError`        a malformed recording (:mod:`anodec.data`)
:class:`RecordingExistsError`  a write that would replace a recording
:class:`CheckpointError`       a checkpoint that cannot be loaded (:mod:`anodec.checkpoint`)
:class:`ExportError`           a controller or request that cannot be exported (:mod:`anodec.export`)
:class:`UnstableControllerWarning`  a controller unstable on its own (:mod:`anodec.loop`, :func:`anodec.export`)
:class:`TuningWarning`         :func:`anodec.tune_pid`'s gains track no better than holding the start angle
:class:`PoorTuningError`       the same, with ``tune_pid(..., on_poor="raise")``
:class:`PoorDesignWarning`     :func:`anodec.design` returns a controller no better than holding the start angle
=============================  ====================================================================================

The rig driver's own (``SafeStop``, ``RigKeyError``, ``StopNotAcknowledged``, ...) are in :mod:`anodec.rig`.
"""

from __future__ import annotations

__all__ = ["RigError", "DesignInterrupted", "RecordingError", "RecordingExistsError", "CheckpointError", "ExportError",
           "UnstableControllerWarning", "TuningWarning", "PoorTuningError",
           "PoorDesignWarning"]


class RigError(RuntimeError):
    """A rig returned something that is not a finite angle in a plausible range, or a controller asked for a
    non-finite or non-numeric command (which is never sent; a rig with ``safe_stop()`` is stopped first)."""


class DesignInterrupted(KeyboardInterrupt):
    """:func:`anodec.design` was interrupted (Ctrl-C or SIGTERM); what was done so far is attached.

    A subclass of :class:`KeyboardInterrupt`, so it ends a script like Ctrl-C does.

    Attributes
    ----------
    stage : str
        Where it was interrupted: the paper recipe's ``"probing"``, ``"model"``, ``"controller"``; the PI-loop
        recipe's ``"tuning"``, ``"probing"``, ``"model"``, ``"controller"``, ``"loop"``.
    signal_name : str
        ``"SIGINT"`` or ``"SIGTERM"``.
    trials : list of Trial
        Every probing trial completed before the interruption.
    recordings : list of pathlib.Path
        Their recordings, if ``record_to`` was given (written as each trial ended).
    dataset : ProbingData or None
        The probing data, once probing is complete.
    model, model_fit : NeuralODEModel, FitResult or None
        The model (best snapshot so far) and its fit, if model learning started.
    controller, controller_fit : NeuralODEController, FitResult or None
        Same for the controller.
    """

    def __init__(self, stage: str, signal_name: str, *, trials=(), recordings=(), dataset=None, model=None,
                 model_fit=None, controller=None, controller_fit=None) -> None:
        self.stage, self.signal_name = stage, signal_name
        self.trials, self.recordings = list(trials), list(recordings)
        self.dataset, self.model, self.model_fit = dataset, model, model_fit
        self.controller, self.controller_fit = controller, controller_fit
        kept = f"{len(self.trials)} probing trial(s) kept" + (f", recorded as {len(self.recordings)} file(s)"
                                                              if self.recordings else "")
        super().__init__(f"design() interrupted by {signal_name} during {stage}; {kept}"
                         + ("; no controller was trained on the interrupted model" if stage == "model" else ""))


class RecordingError(ValueError):
    """A recording is malformed; the message names the file, the row/line and the field."""


class RecordingExistsError(RecordingError, FileExistsError):
    """Writing would replace an existing recording or a crash leftover (``overwrite=True`` to replace)."""


class CheckpointError(ValueError):
    """A checkpoint is missing, inconsistent, damaged or of an unknown kind (every load failure)."""


class ExportError(ValueError):
    """The controller, its ``dt`` or the requested export is invalid."""


class UnstableControllerWarning(UserWarning):
    """The controller's linear part has a pole outside the unit circle: on its own (loop open, output not
    saturated) its state grows without bound. Such a controller can work in closed loop, but it winds up when
    the loop is opened (a sensor fault, a saturated actuator)."""


class TuningWarning(UserWarning):
    """:func:`anodec.tune_pid` returned gains whose training RMSE is not clearly below that of holding the start
    angle (``HOLD_MARGIN`` of it); the message gives both numbers, the gains and the tuner's path. Recipes that start
    from the tuner warn through it."""


class PoorTuningError(RuntimeError):
    """:func:`anodec.tune_pid` with ``on_poor="raise"``: the gains track no better than holding the start angle.

    Attributes
    ----------
    pid : PID
        The gains the tuner would have returned (``pid.tuning`` has both costs and the tuner's path).
    """

    def __init__(self, message: str, *, pid) -> None:
        super().__init__(message)
        self.pid = pid


class PoorDesignWarning(UserWarning):
    """:func:`anodec.design` returns a controller that tracks no better than holding the start angle.

    The recipes that run rig trials compare the kept controller's RMSE on them with holding the angle each trial
    started at (no extra rig time); the paper recipe, which runs none, compares on its own learned model. The
    message gives both numbers and where they were measured; ``DesignResult.config["hold_still"]`` has them too.
    """
