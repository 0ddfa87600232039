"""Short reprs of the result containers and controllers, and their Jupyter HTML (a table and an inline thumbnail)."""

from __future__ import annotations

import base64
import html.parser
import re

import numpy as np
import pytest

from anodec import PID, NeuralODEController, NeuralODEModel
from anodec.controllers import TuneResult
from anodec.pipeline import DesignResult, ProbingData, Trial
from anodec.training import FitResult


def _fit(steps: int) -> FitResult:
    f = FitResult(best_step=steps // 2, best_val_loss=1e-3, steps_done=steps, elapsed_s=1.5)
    f.history = {"step": list(range(steps)), "train_loss": list(np.linspace(1, 0.1, steps)),
                 "val_step": list(range(0, steps, 10)), "val_loss": list(np.linspace(1, 0.01, len(range(0, steps, 10))))}
    return f


def _data(samples: int) -> ProbingData:
    rng = np.random.default_rng(0)
    return ProbingData(u=rng.uniform(-6, 6, (3, samples)), phi=rng.uniform(-1, 1, (3, samples)), dt=0.01,
                       u_min=-6.0, u_max=6.0, phi_min=-1.0, phi_max=1.0)


def _result(steps: int, samples: int = 200) -> DesignResult:
    return DesignResult(model=NeuralODEModel(), controller=NeuralODEController(), dataset=_data(samples), model_fit=_fit(steps),
                        controller_fit=_fit(steps), config={"seed": 0, "model_steps": steps, "controller_steps": steps, "train_time_s": 12.3})


def _trial(samples: int, reference: bool = True) -> Trial:
    t = np.arange(samples) * 0.01
    return Trial(t=t, u=np.sin(t), phi=0.5 * np.cos(t), reference=np.full(samples, 0.2) if reference else None)


def test_design_result_repr_is_a_few_lines_whatever_the_step_count():
    short, long = repr(_result(20, 100)), repr(_result(50_000, 5_000))
    assert len(long) < 700 and abs(len(long) - len(short)) < 20, long
    assert long.count("\n") == short.count("\n") < 12
    for dump in ("array(", "tensor(", "np.float64", "[0.", "history"):
        assert dump not in long
    assert "50000 of 50000 steps, best at 25000" in long and "validation RMSE 1.81 deg" in long  # sqrt(1e-3) rad
    assert "NeuralODEController(latent_size=5, u=[-6, 6], parameters=46)" in long and "seed 0" in long


def test_a_kept_pid_and_an_ensemble_are_named():
    r = _result(10)
    r.controller, r.ensemble, r.config = PID(kp=np.float64(1.5), ki=np.float64(20.0)), [NeuralODEModel()] * 3, {"recipe": "robust", "seed": 1, "rig_time_s": 64.0}
    text = repr(r)
    assert "recipe: robust, seed 1" in text and "PID(kp=1.5, ki=20.0, kd=0.0, u_min=-6.0, u_max=6.0) (the tuned PI start, kept" in text
    assert "ensemble: 3 models" in text and "rig time: 64 s" in text


def test_trial_probing_data_and_fit_reprs_are_one_line_of_bounded_length():
    for samples in (10, 100_000):
        for text in (repr(_trial(samples)), repr(_trial(samples, reference=False)), repr(_data(samples)), repr(_fit(samples))):
            assert "\n" not in text and len(text) < 220 and "array(" not in text, text
    assert repr(_trial(500)).startswith("Trial(closed loop, samples 500 (5 s at dt = 0.01 s), RMSE ")
    assert repr(_trial(500, reference=False)).startswith("Trial(open loop (probing), samples 500")
    assert repr(_data(500)).startswith("ProbingData(3 trials x 500 samples (2 train, 1 validation), dt=0.01 s, 5 s each")


def test_pid_repr_has_plain_floats_the_options_that_differ_and_round_trips():
    pid = PID(kp=np.float64(49.43107687975283), ki=np.float64(988.6215375950566))
    assert repr(pid) == "PID(kp=49.43107687975283, ki=988.6215375950566, kd=0.0, u_min=-6.0, u_max=6.0)"
    assert eval(repr(pid), {"PID": PID}) == pid
    other = PID(kp=1.0, ki=2.0, feedforward=0.5, anti_windup=False)
    assert repr(other).endswith("u_max=6.0, feedforward=0.5, anti_windup=False)") and eval(repr(other), {"PID": PID}) == other


def test_tune_result_and_controller_reprs_are_short():
    history = [{"kp": np.float64(k), "ki": np.float64(2 * k), "cost": float(k), "aborted": False} for k in range(1, 200)]
    r = TuneResult(rig_time_s=30.0, trials=12, aborted=1, ku=np.float64(109.8468), tu=0.06, rule="range-fallback",
                   initial=(np.float64(49.4310768), np.float64(988.62)), best_cost=13.8255, history=history)
    text = repr(r)
    assert len(text) < 250 and "np.float64" not in text and "199 candidates" in text and "ku=109.8" in text, text
    c = NeuralODEController(latent_size=3, anti_windup=2.0, feedthrough=True)
    assert repr(c) == "NeuralODEController(latent_size=3, u=[-6, 6], anti_windup=2.0, feedthrough=True, parameters=24)"  # 15 + 3 + 3 + 1 + D: 2
    assert repr(NeuralODEModel()) == "NeuralODEModel(latent_size=9, parameters=109)"


class _Tags(html.parser.HTMLParser):
    VOID = {"img", "br"}

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.images: list[dict] = []

    def handle_starttag(self, tag, attrs):
        if tag in self.VOID:
            self.images.append(dict(attrs))
        else:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self.images.append(dict(attrs)) if tag == "img" else None

    def handle_endtag(self, tag):
        assert self.stack and self.stack.pop() == tag, f"unbalanced </{tag}>"


@pytest.mark.parametrize("obj", [_result(300), _trial(300)], ids=["DesignResult", "Trial"])
def test_repr_html_is_a_table_and_a_png_thumbnail_and_leaves_matplotlib_alone(obj):
    matplotlib = pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    backend, figures = matplotlib.get_backend(), plt.get_fignums()
    text = obj._repr_html_()
    assert matplotlib.get_backend() == backend and plt.get_fignums() == figures
    parser = _Tags()
    parser.feed(text)
    parser.close()
    assert parser.stack == [] and "<table>" in text and "<img" in text
    (img,) = parser.images
    png = base64.b64decode(re.fullmatch(r"data:image/png;base64,(.+)", img["src"]).group(1))
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and 2_000 < len(png) < 60_000
    assert len(text) < 90_000  # a thumbnail, not a figure
