"""The command line: help and defaults, --version, validation before any work, design/evaluate/export end to end."""

from __future__ import annotations

import argparse
import json
import shutil

import pytest

import anodec
from anodec import cli
from anodec.paper import paths

TINY = ["--model-steps", "20", "--controller-steps", "5", "--trial-duration", "1", "--no-progress"]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_bare_anodec_prints_help_and_exits_0(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: anodec") and all(name in out for name in ("reproduce", "design", "evaluate", "tune-pid", "export"))


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"anodec {anodec.__version__}"


def test_every_option_has_help_and_a_default():
    fmt = cli._HelpFormatter("anodec")
    for name, sub in _subparsers(cli.build_parser()).items():
        if name == "export":
            continue
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS or not action.option_strings:
                continue
            text = fmt._get_help_string(action)
            assert action.help and "default" in text, f"anodec {name} {action.option_strings[0]}: {text!r}"


def test_export_is_wired_to_anodec_export(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["export", "--help"])
    assert exc.value.code == 0 and "usage: anodec export" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["design", "--model-steps", "0"], "--model-steps must be a positive integer"),
        (["design", "--controller-steps", "-3"], "--controller-steps must be a positive integer"),
        (["design", "--seed", "-1"], "--seed must be a non-negative integer"),
        (["design", "--trial-duration", "nan"], "--trial-duration must be a finite positive number"),
        (["design", "--trial-duration", "0"], "--trial-duration must be a finite positive number"),
        (["design", "--n-trials", "1"], "--n-trials must be at least 2"),
        (["design", "--pi-kp", "inf"], "--pi-kp must be finite"),
        (["design", "--udp", "nohost"], "expected HOST:PORT"),
        (["design", "--udp", "host:70000"], "expected HOST:PORT"),
        (["design", "--data", "/nonexistent/dir"], "no such folder"),
        (["design", "--out", "/proc/anodec-test"], "cannot write there"),
        (["design", "--out", "pyproject.toml"], "exists and is not a folder"),
        (["evaluate", "/nonexistent/controller.pt"], "not a readable checkpoint"),
        (["reproduce", "--root", "/tmp"], "not a checkout of the anodec repository"),
        (["reproduce", "--jobs", "0"], "--jobs must be a positive integer"),
        (["tune-pid", "--budget-s", "-1"], "--budget-s must be a finite positive number"),
    ],
)
def test_bad_arguments_get_one_line_and_exit_2_before_any_work(argv, message, capsys, monkeypatch, tmp_path):
    def must_not_run(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(anodec, "design", must_not_run)
    monkeypatch.setattr(cli, "_plant", must_not_run)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"anodec {argv[0]}: error: ") and message in err, err


def test_tune_pid_prints_and_saves_the_gains(capsys, tmp_path):
    assert cli.main(["tune-pid", "--budget-s", "15", "--out", str(tmp_path)]) == 0
    assert "tune-pid: kp=" in capsys.readouterr().out
    saved = json.loads((tmp_path / "pid.json").read_text())
    assert saved["kp"] > 0 and saved["ki"] >= 0
    assert cli.main(["tune-pid", "--budget-s", "15", "--out", str(tmp_path)]) == 2  # nothing overwritten
    assert "pid.json" in capsys.readouterr().err


def test_tune_pid_on_poor_raise_fails_with_the_tuners_numbers_and_writes_nothing(capsys, tmp_path, monkeypatch):
    from anodec import PID
    from anodec.errors import PoorTuningError

    seen = {}

    def poor_tuner(rig, *, seed, budget_s, on_poor):
        seen["on_poor"] = on_poor
        if on_poor == "raise":
            raise PoorTuningError("tune_pid: the tuned PI (kp=0.03, ki=0.016) tracks ... no better than holding", pid=None)
        return PID(kp=0.03, ki=0.016, kd=0.0, u_min=-6.0, u_max=6.0)

    monkeypatch.setattr(cli, "_tune_pid_function", lambda: poor_tuner)
    assert cli.main(["tune-pid", "--budget-s", "15", "--on-poor", "raise", "--out", str(tmp_path)]) == 1
    assert seen["on_poor"] == "raise" and "no better than holding" in capsys.readouterr().err
    assert not (tmp_path / "pid.json").exists()
    assert cli.main(["tune-pid", "--budget-s", "15", "--out", str(tmp_path)]) == 0 and seen["on_poor"] == "warn"


def test_reproduce_outside_a_checkout_says_how_to_point_at_one(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(paths.ROOT_ENV, raising=False)
    monkeypatch.setattr(paths, "_package_parent", lambda: tmp_path)
    with pytest.raises(paths.RootNotFoundError, match="--root DIR, or set ANODEC_ROOT"):
        paths.find_root()
    assert cli.main(["reproduce", "--quick"]) == 2
    assert "--root DIR, or set ANODEC_ROOT" in capsys.readouterr().err


def test_root_from_the_environment_and_from_cwd(tmp_path, monkeypatch):
    root = paths.repo_root()
    monkeypatch.chdir(root / "notebooks")
    monkeypatch.setattr(paths, "_package_parent", lambda: tmp_path)
    monkeypatch.delenv(paths.ROOT_ENV, raising=False)
    assert paths.find_root() == root and paths.data_dir() == root / "data"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(paths.ROOT_ENV, str(root))
    assert paths.find_root() == root




def test_design_on_the_twin_prints_fit_and_evaluation_and_saves_dt_and_ranges(tmp_path, capsys):
    out = tmp_path / "d"
    assert cli.main(["design", *TINY, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "model fit: RMSE" in text and "deg on the validation trial" in text
    assert "evaluation on digital twin of Setup 1" in text and "ANODEC beats the PI on" in text
    meta = json.loads((out / "controller.json").read_text())
    assert meta["dt"] == 0.01 and meta["ranges"] == {"u_min": -6.0, "u_max": 6.0, "phi_min": -1.0, "phi_max": 1.0}
    assert meta["extra"]["model_rmse"]["unit"] == "deg" and len(meta["extra"]["evaluation"]) == 3
    # nothing overwritten without --overwrite
    assert cli.main(["design", *TINY, "--out", str(out)]) == 2
    assert "already holds" in capsys.readouterr().err
    # evaluate and export the saved controller
    assert cli.main(["evaluate", str(out / "controller.pt"), "--references", "2", "--out", str(out)]) == 0
    assert json.loads((out / "evaluation.json").read_text())["rows"][1]["reference"] == "double_step_01"
    assert cli.main(["export", str(out / "controller.pt"), "--out", str(out / "export")]) == 0
    assert (out / "export" / "anodec_controller.c").is_file()


def test_design_from_recorded_data(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    for src in sorted((paths.data_dir() / "setup1").glob("probe_0*")):
        shutil.copy(src, data / src.name)
    out = tmp_path / "d"
    assert cli.main(["design", "--data", str(data), "--model-steps", "20", "--controller-steps", "5", "--eval-references", "1", "--no-progress", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "recorded data in" in text and "(6 trials of 5 s)" in text and "evaluation on the learned model" in text
    assert json.loads((out / "model.json").read_text())["dt"] == 0.01


def test_design_on_a_mujoco_model(tmp_path, capsys):
    pytest.importorskip("mujoco")
    from anodec.plants.mujoco import TENDON_ELBOW_XML

    out = tmp_path / "d"
    assert cli.main(["design", "--mujoco", str(TENDON_ELBOW_XML), "--model-steps", "10", "--controller-steps", "3",
                     "--trial-duration", "1", "--eval-references", "1", "--no-progress", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "MuJoCo model" in text and "model fit: RMSE" in text and (out / "controller.pt").exists()
    assert cli.main(["design", "--mujoco", str(TENDON_ELBOW_XML), "--actuator", "nope", "--out", str(tmp_path / "e")]) == 2
    assert "actuator 'nope' not in the model" in capsys.readouterr().err


def test_design_from_a_data_folder_skips_reference_recordings(tmp_path, capsys):
    # data/setup1 holds the probing trials and the evaluation references (no u column) side by side
    out = tmp_path / "d"
    assert cli.main(["design", "--data", str(paths.data_dir() / "setup1"), *TINY, "--eval-references", "0",
                     "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "without both u and phi columns skipped" in text and "6 trials of 5 s" in text
