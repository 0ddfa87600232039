"""Model learning on real measured data: the pneu-sim antagonistic-PAM recording e2_5050."""

from __future__ import annotations

import numpy as np
import pytest

import anodec
from anodec.data import load_recording
from anodec.paper.realdata import REAL_DATA_DIR, REAL_STEM, load_real_pam, load_real_pam_recording

from .conftest import BACKEND


def _rmse_deg(a, b) -> float:
    return float(np.degrees(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))))


def test_committed_recording() -> None:
    csv = REAL_DATA_DIR / f"{REAL_STEM}.csv"
    assert csv.stat().st_size < 200_000
    assert (REAL_DATA_DIR / "README.md").is_file()
    rec = load_recording(csv)  # validates checksum, sampling and ranges
    assert rec.meta["license"] == "Apache-2.0"
    assert rec.n_samples == 2803 and rec.meta["sample_rate_hz"] == 100.0
    assert np.abs(rec.u).max() == pytest.approx(1.0, abs=1e-6)  # F r peaks at exactly +-1
    assert np.degrees(rec.phi.min()) == pytest.approx(-4.48, abs=0.05)
    assert np.degrees(rec.phi.max()) == pytest.approx(6.06, abs=0.05)


def test_windows() -> None:
    d = load_real_pam()
    assert d.u.shape == (5, 500) and d.n_val == 1
    assert np.abs(d.u).max() == pytest.approx(6.0, abs=1e-5)
    rec = load_real_pam_recording()
    assert np.array_equal(d.phi[-1], rec.phi[2000:2500])  # validation = the later 20-25 s window
    # half-cycle windows start in nearly the same state
    assert np.all(np.abs(np.degrees(d.phi[:, 0])) < 2.0)
    with pytest.raises(ValueError, match="window"):
        load_real_pam(window=10.0, stride=20.0)


def test_fit_model_on_real_data() -> None:
    """The paper's neural-ODE model (latent 9) learns the real hysteretic joint in a short budget."""
    d = load_real_pam()
    (ut, yt), (uv, yv) = d.train, d.val
    model, fit = anodec.fit_model(ut, yt, uv, yv, dt=d.dt, steps=600, lr=1e-2, backend=BACKEND, progress=False)
    assert fit.stopped == "completed"
    before = float(np.degrees(np.sqrt(fit.history["val_loss"][0])))
    after = float(np.degrees(np.sqrt(fit.best_val_loss)))
    # trivial baselines: the training mean, and a static linear map phi = a u + b fit on the training windows
    mean_rmse = _rmse_deg(yv, yt.mean())
    a, b = np.polyfit(ut.ravel(), yt.ravel(), 1)
    linear_rmse = _rmse_deg(yv, a * uv + b)
    assert after < before / 20
    assert after < mean_rmse / 5
    assert after < 0.6 * linear_rmse
