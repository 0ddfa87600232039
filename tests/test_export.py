"""Controller export: JSON, C99 (compiled and compared with the Python runtime), python-control, CLI."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

import anodec
from anodec import checkpoint
from anodec.controllers import NeuralControllerRuntime, NeuralODEController
from anodec.export import ExportError, export, folded_controller, main, to_statespace
from anodec.pipeline import DesignResult, ProbingData
from anodec.training import FitResult

DT = 0.01
CC = shutil.which("cc")

DRIVER = r"""
#include <stdio.h>
#include "anodec_controller.h"
int main(void) {
    anodec_controller_state s;
    double phi, ref;
    anodec_controller_reset(&s);
    while (scanf("%lf %lf", &phi, &ref) == 2) {
        if (phi != phi) { anodec_controller_reset(&s); continue; } /* NaN line: reset */
        printf("%.17g\n", anodec_controller_step(&s, phi, ref));
    }
    return 0;
}
"""


def make_controller(seed: int = 3, scale: float = 4.0) -> NeuralODEController:
    """A controller with stable, lively dynamics whose output saturates at times (like a trained one)."""
    c = NeuralODEController(5, -6.0, 6.0, seed=seed)
    with torch.no_grad():
        c.A1.mul_(scale)
        c.A1[:, :5] -= 2.5 * torch.eye(5, dtype=c.A1.dtype)
        c.A2.mul_(5 * scale)
    return c.requires_grad_(False)


def signals(n: int = 10_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ref = np.repeat(rng.uniform(-0.8, 0.8, n // 250 + 1), 250)[:n]
    phi = 0.9 * np.sin(np.arange(n) * DT * 1.3) + 0.02 * rng.standard_normal(n)
    return phi, ref


def python_run(controller, phi, ref) -> np.ndarray:
    rt = NeuralControllerRuntime(controller, DT)
    rt.reset()
    return np.array([rt.step(float(p), float(r)) for p, r in zip(phi, ref)])


def compile_driver(out: Path, tmp_path: Path, driver: str = DRIVER) -> str:
    """Compile the export in ``out`` with ``driver`` (default :data:`DRIVER`; strict C99); return the executable."""
    Path(out, "driver.c").write_text(driver)
    exe = str(tmp_path / "driver")
    subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-o", exe, "driver.c", "anodec_controller.c", "-lm"],
                   cwd=out, check=True, capture_output=True, text=True)
    return exe


def run_c_with_reset(exe: str, phi: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, int]:
    """Run the compiled controller on ``phi``/``ref`` with a reset (a NaN line) half-way; return u and the half."""
    half = len(phi) // 2
    lines = "".join(f"{p:.17g} {r:.17g}\n" for p, r in zip(phi[:half], ref[:half])) + "nan 0\n" + \
        "".join(f"{p:.17g} {r:.17g}\n" for p, r in zip(phi[half:], ref[half:]))
    out = subprocess.run([exe], input=lines, capture_output=True, text=True, check=True).stdout.split()
    return np.array([float(v) for v in out]), half


@pytest.fixture
def controller() -> NeuralODEController:
    return make_controller()


@pytest.mark.skipif(CC is None, reason="no system C compiler (cc)")
def test_c_export_matches_python_runtime(tmp_path, controller):
    paths = export(controller, tmp_path / "out", dt=DT, ranges={"phi_min": -1.0, "phi_max": 1.0}, seed=7, data_hash="abc")
    assert set(paths) == {"json", "h", "c"}
    header = paths["h"].read_text()
    for decl in (
        "typedef struct { double xi[ANODEC_NX]; } anodec_controller_state;",
        "void anodec_controller_reset(anodec_controller_state *s);",
        "double anodec_controller_step(anodec_controller_state *s, double phi, double reference);",
        "#define ANODEC_NX 5",
    ):
        assert decl in header
    exe = compile_driver(tmp_path / "out", tmp_path)
    phi, ref = signals()
    u_c, half = run_c_with_reset(exe, phi, ref)  # a NaN line resets; the second half runs from a zero state again
    u_py = np.concatenate([python_run(controller, phi[:half], ref[:half]), python_run(controller, phi[half:], ref[half:])])
    assert u_c.shape == (10_000,)
    diff = np.abs(u_c - u_py)
    print(f"C vs Python runtime, 10,000 samples: max abs diff {diff.max():.3g}, bit-identical {np.mean(diff == 0):.0%}")
    assert diff.max() <= 1e-9
    # the comparison exercises the interior and both saturation bounds
    assert np.ptp(u_py) > 3.0 and (np.abs(u_py) > 5.9).any() and (np.abs(u_py) < 4.0).any()


def test_json_holds_weights_dt_ranges_provenance(tmp_path, controller):
    paths = export(controller, tmp_path, dt=DT, formats=("json",), ranges={"phi_min": -1.2, "phi_max": 0.9}, seed=5, data_hash="d" * 64)
    assert set(paths) == {"json"}
    doc = json.loads(paths["json"].read_text())
    assert doc["dt"] == DT
    assert doc["ranges"] == {"u_min": -6.0, "u_max": 6.0, "phi_min": -1.2, "phi_max": 0.9}
    assert doc["hyperparameters"]["latent_size"] == 5
    assert doc["provenance"]["seed"] == 5 and doc["provenance"]["data_hash"] == "d" * 64
    assert doc["provenance"]["anodec_version"] == anodec.__version__
    np.testing.assert_array_equal(np.array(doc["weights"]["A1"]), controller.A1.numpy())  # exact: JSON floats round-trip
    # the discrete matrices in the JSON reproduce the runtime exactly
    M, N, a2, b2 = (np.array(doc["discrete"][k]) for k in ("M", "N", "a2", "b2"))
    phi, ref = signals(2000, seed=1)
    xi, u = np.zeros(5), []
    for p, r in zip(phi, ref):
        z = np.tanh(a2 @ xi + b2)
        u.append(min(max(12.0 * (0.5 * z + 0.5) - 6.0, -6.0), 6.0))
        xi = M @ xi + N @ np.array([p, r, 1.0])
    np.testing.assert_allclose(u, python_run(controller, phi, ref), atol=1e-12, rtol=0)


@pytest.mark.parametrize("dt", [None, 0.0, -0.01, float("nan"), float("inf"), "0.01", True])
def test_export_without_valid_dt_is_refused(tmp_path, controller, dt):
    with pytest.raises(ExportError, match="dt"):
        export(controller, tmp_path, dt=dt)
    assert not list(tmp_path.iterdir())


def test_bad_requests_are_refused(tmp_path, controller):
    with pytest.raises(ExportError, match="onnx"):
        export(controller, tmp_path, dt=DT, formats=("onnx",))
    with pytest.raises(ExportError, match="phi_min"):
        export(controller, tmp_path, dt=DT, ranges={"phi_min": 1.0, "phi_max": -1.0})
    with pytest.raises(ExportError, match="u_min"):
        export(controller, tmp_path, dt=DT, ranges={"u_min": -3.0})
    with pytest.raises(ExportError, match="NeuralODEController or a PID, got dict"):
        export({"kp": 2.0}, tmp_path, dt=DT)
    with torch.no_grad():
        controller.A1[0, 0] = float("nan")
    with pytest.raises(ExportError, match="not finite"):
        export(controller, tmp_path, dt=DT)
    assert not list(tmp_path.iterdir())


def test_files_are_0644_and_not_overwritten(tmp_path, controller):
    old = os.umask(0o077)  # even a strict umask gives colleagues read access
    try:
        paths = export(controller, tmp_path, dt=DT)
    finally:
        os.umask(old)
    for p in paths.values():
        assert stat.S_IMODE(p.stat().st_mode) == 0o644, p
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    before = {k: p.read_bytes() for k, p in paths.items()}
    with pytest.raises(FileExistsError, match="overwrite"):
        export(make_controller(seed=9), tmp_path, dt=DT)
    assert {k: p.read_bytes() for k, p in paths.items()} == before
    # only the C files exist: a JSON export does not collide, a C export does
    paths["json"].unlink()
    with pytest.raises(FileExistsError, match="anodec_controller.h"):
        export(make_controller(seed=9), tmp_path, dt=DT)
    assert not paths["json"].exists()
    export(make_controller(seed=9), tmp_path, dt=DT, overwrite=True)
    assert paths["c"].read_bytes() != before["c"]


@pytest.mark.parametrize("kept", ["neural", "pid"])
def test_design_result_supplies_dt_ranges_and_provenance(tmp_path, controller, kept):
    controller = controller if kept == "neural" else anodec.PID(kp=20.0, ki=150.0)  # a recipe may keep its tuned PI
    rng = np.random.default_rng(0)
    data = ProbingData(rng.uniform(-6, 6, (3, 50)), rng.uniform(-1, 1, (3, 50)), 0.02, -6.0, 6.0, -1.1, 1.1)
    result = DesignResult(controller=controller, model=None, dataset=data, model_fit=FitResult(), controller_fit=FitResult(), config={"seed": 11})
    doc = json.loads(anodec.export(result, tmp_path, dt=None, formats=["json"])["json"].read_text())
    assert doc["dt"] == 0.02 and doc["ranges"]["phi_min"] == -1.1
    assert doc["provenance"]["seed"] == 11 and doc["provenance"]["data_hash"] == data.fingerprint()
    assert doc["class"] == type(controller).__name__


def test_statespace_is_the_linear_part(controller):
    control = pytest.importorskip("control")
    sys_, out_map = to_statespace(controller, dt=DT)
    assert isinstance(sys_, control.StateSpace) and sys_.dt == DT
    assert (sys_.ninputs, sys_.noutputs, sys_.nstates) == (3, 1, 5)
    phi, ref = signals(1500, seed=2)
    w = np.vstack([phi, ref, np.ones_like(phi)])
    z = np.asarray(control.forced_response(sys_, T=np.arange(phi.size) * DT, U=w).outputs).ravel()
    np.testing.assert_allclose(out_map(z), python_run(controller, phi, ref), atol=1e-10, rtol=0)
    with pytest.raises(ExportError, match="dt"):
        to_statespace(controller, dt=None)


def test_cli_exports_a_checkpoint(tmp_path, controller, capsys):
    folded_controller(controller, DT)  # sanity: exportable
    checkpoint.save(controller, tmp_path / "ck" / "controller", seed=3, data_hash="h", dt=DT, ranges={"phi_min": -1.0, "phi_max": 1.0})
    sidecar = checkpoint.read_sidecar(tmp_path / "ck" / "controller")
    assert sidecar["dt"] == DT and sidecar["ranges"] == {"phi_min": -1.0, "phi_max": 1.0}
    assert main([str(tmp_path / "ck" / "controller.pt"), "--out", str(tmp_path / "out")]) == 0
    doc = json.loads((tmp_path / "out" / "anodec_controller.json").read_text())
    assert doc["dt"] == DT and doc["ranges"]["phi_max"] == 1.0 and doc["provenance"]["seed"] == 3
    assert (tmp_path / "out" / "anodec_controller.c").exists()
    # a second run refuses to overwrite; --overwrite replaces
    assert main([str(tmp_path / "ck" / "controller"), "--out", str(tmp_path / "out")]) == 2
    assert "overwrite" in capsys.readouterr().err
    assert main([str(tmp_path / "ck" / "controller"), "--out", str(tmp_path / "out"), "--overwrite", "--format", "json"]) == 0


def test_cli_without_dt_is_refused(tmp_path, controller, capsys):
    checkpoint.save(controller, tmp_path / "controller")  # an older checkpoint: no dt in the sidecar
    assert main([str(tmp_path / "controller"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "dt" in err and "--dt" in err
    assert not (tmp_path / "out").exists()
    assert main([str(tmp_path / "controller"), "--out", str(tmp_path / "out"), "--dt", "0.01"]) == 0
    assert json.loads((tmp_path / "out" / "anodec_controller.json").read_text())["dt"] == 0.01


def make_aw_controller(feedthrough: bool = False, zone: float = 0.0) -> NeuralODEController:
    from anodec.controllers import pi_controller

    c = pi_controller(8.0, 60.0, -6.0, 6.0, anti_windup=True, feedthrough=feedthrough, anti_windup_zone=zone)
    if feedthrough:
        with torch.no_grad():
            c.D[0, 1] *= 1.3  # reference and angle weights differ, as after training
    return c.requires_grad_(False)


@pytest.mark.skipif(CC is None, reason="no system C compiler (cc)")
@pytest.mark.parametrize("feedthrough", [False, True])
@pytest.mark.parametrize("zone", [0.0, 2.0])
def test_c_export_with_anti_windup_matches_python_runtime(tmp_path, feedthrough, zone):
    c = make_aw_controller(feedthrough, zone)
    paths = export(c, tmp_path / "out", dt=DT, ranges={"phi_min": -1.0, "phi_max": 1.0})
    assert "ANODEC_AW" in paths["c"].read_text()
    assert ("ANODEC_AW_ZONE" in paths["c"].read_text()) == bool(zone)
    assert ("anodec_d[2]" in paths["c"].read_text()) == feedthrough
    doc = json.loads(paths["json"].read_text())
    assert doc["discrete"]["anti_windup"] == c.anti_windup and len(doc["discrete"]["n_aw"]) == 5
    assert ("d" in doc["discrete"]) == feedthrough
    assert doc["discrete"].get("anti_windup_zone", 0.0) == zone
    assert doc["hyperparameters"].get("anti_windup_zone", 0.0) == zone
    (tmp_path / "out" / "driver.c").write_text(DRIVER)
    exe = tmp_path / "driver"
    subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-o", str(exe),
                    "driver.c", "anodec_controller.c", "-lm"], cwd=tmp_path / "out", check=True, capture_output=True, text=True)
    phi, ref = signals(3000, seed=5)
    ref = 3.0 * ref  # far references: the PI saturates and the anti-windup term acts
    lines = "".join(f"{p:.17g} {r:.17g}\n" for p, r in zip(phi, ref))
    out = subprocess.run([str(exe)], input=lines, capture_output=True, text=True, check=True).stdout.split()
    u_c, u_py = np.array([float(v) for v in out]), python_run(c, phi, ref)
    assert np.max(np.abs(u_c - u_py)) <= 1e-9
    assert (np.abs(u_py) > 5.9).mean() > 0.1


def test_plain_controller_c_source_has_no_anti_windup(controller):
    from anodec.export import c_sources

    _, src = c_sources(folded_controller(controller, DT), {}, {})
    assert "anodec_n_aw" not in src and "double z = 0.0, u, next[ANODEC_NX];" in src


@pytest.mark.parametrize("feedthrough", [False, True])
@pytest.mark.parametrize("zone", [0.0, 2.0])
def test_statespace_with_anti_windup_has_the_feedback_input(feedthrough, zone):
    pytest.importorskip("control")
    c = make_aw_controller(feedthrough, zone)
    sys_, out_map = to_statespace(c, dt=DT)
    assert sys_.ninputs == 4
    phi, ref = signals(800, seed=2)
    ref = 3.0 * ref
    x = np.zeros(5)
    A, B, C, D = (np.asarray(m) for m in (sys_.A, sys_.B, sys_.C, sys_.D))
    us = []
    for p, r in zip(phi, ref):  # close the aw input around the linear part by hand
        z = float((C @ x + D[:, :3] @ np.array([p, r, 1.0]))[0])
        w = c.anti_windup * ((np.clip(z, -zone, zone) if zone else np.tanh(z)) - z)
        us.append(float(out_map(z)))
        x = A @ x + B @ np.array([p, r, 1.0, w])
    np.testing.assert_allclose(us, python_run(c, phi, ref), atol=1e-10, rtol=0)


def pid_python_run(pid, phi, ref) -> np.ndarray:
    rt = pid.runtime(DT)
    rt.reset()
    return np.array([rt.step(float(p), float(r)) for p, r in zip(phi, ref)])


@pytest.mark.skipif(CC is None, reason="no system C compiler (cc)")
@pytest.mark.parametrize("pid", [
    anodec.PID(kp=22.9, ki=157.0),  # a tuned PI start, saturating on every reference step
    anodec.PID(kp=8.0, ki=60.0, kd=0.3, feedforward=3.0, derivative_filter=0.015),
    anodec.PID(kp=2.0, ki=30.0, anti_windup=False, u_min=-2.0, u_max=5.0),
], ids=["pi", "pid_ff", "no_anti_windup"])
def test_pid_c_export_matches_the_python_runtime(tmp_path, pid):
    paths = export(pid, tmp_path / "out", dt=DT, ranges={"phi_min": -1.0, "phi_max": 1.0}, seed=1)
    header = paths["h"].read_text()
    assert "void anodec_controller_reset(anodec_controller_state *s);" in header
    assert "double anodec_controller_step(anodec_controller_state *s, double phi, double reference);" in header
    exe = compile_driver(tmp_path / "out", tmp_path)  # the same driver: a PID export has the same two entry points
    phi, ref = signals(4_000)
    u_c, half = run_c_with_reset(exe, phi, ref)
    u_py = np.concatenate([pid_python_run(pid, phi[:half], ref[:half]), pid_python_run(pid, phi[half:], ref[half:])])
    assert u_c.shape == u_py.shape == (4_000,)
    assert np.abs(u_c - u_py).max() <= 1e-12
    # both bounds and the interior are exercised
    assert (u_py == pid.u_min).any() and (u_py == pid.u_max).any() and ((u_py > pid.u_min) & (u_py < pid.u_max)).any()


def test_pid_json_export_holds_the_gains(tmp_path):
    pid = anodec.PID(kp=3.5, ki=12.0, kd=0.1)
    data = json.loads(export(pid, tmp_path, dt=DT, formats=["json"], seed=4)["json"].read_text())
    assert data["class"] == "PID" and data["dt"] == DT
    assert data["gains"] == {"kp": 3.5, "ki": 12.0, "kd": 0.1, "feedforward": 0.0, "derivative_filter": 0.02, "anti_windup": True}
    assert data["ranges"]["u_min"] == -6.0 and data["provenance"]["seed"] == 4
    with pytest.raises(ExportError, match="dt"):
        export(pid, tmp_path / "x", dt=None)
    with pytest.raises(ExportError, match="u_min/u_max"):
        export(pid, tmp_path / "y", dt=DT, ranges={"u_min": -5.0, "u_max": 6.0})


def test_cli_exports_a_pid_checkpoint(tmp_path):
    """What ``anodec design`` saves when the PI-loop recipe keeps its tuned PI: a JSON-only checkpoint that exports."""
    pid = anodec.PID(kp=22.9, ki=157.0)
    checkpoint.save(pid, tmp_path / "d" / "controller", seed=0, data_hash="h", dt=DT, ranges={"phi_min": -1.0, "phi_max": 1.0})
    assert not (tmp_path / "d" / "controller.pt").exists() and checkpoint.load(tmp_path / "d" / "controller") == pid
    assert main([str(tmp_path / "d" / "controller.pt"), "--out", str(tmp_path / "out")]) == 0  # the name design prints
    doc = json.loads((tmp_path / "out" / "anodec_controller.json").read_text())
    assert doc["class"] == "PID" and doc["gains"]["kp"] == 22.9 and doc["dt"] == DT and doc["ranges"]["phi_max"] == 1.0
