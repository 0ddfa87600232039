"""``anodec design`` / ``reproduce``: arguments and the output folder are checked before any training (issue 12).

Adapted to the full CLI of issue 13 (``anodec.cli._validate_args``): a bad argument is one line on stderr and
exit status 2, returned by ``cli.main`` (argparse's own type errors still raise ``SystemExit(2)``).
"""

from __future__ import annotations

import pytest

from anodec import cli


@pytest.fixture
def no_training(monkeypatch):
    import anodec

    def fail(*a, **k):
        raise AssertionError("design() must not start")

    monkeypatch.setattr(anodec, "design", fail)


def _status(argv: list[str]) -> int | str | None:
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize("args, match", [
    (["--model-steps", "0"], "model-steps"), (["--controller-steps", "-2"], "controller-steps"),
    (["--seed", "-1"], "seed"), (["--seed", "1.5"], "seed"), (["--seed", str(2**32)], "seed"), (["--trial-duration", "nan"], "trial-duration"),
    (["--trial-duration", "0"], "trial-duration"), (["--trial-duration", "abc"], "trial-duration"),
])
def test_bad_arguments_are_clear_errors(args, match, capsys, no_training):
    assert _status(["design", *args]) == 2
    assert match in capsys.readouterr().err


def test_unwritable_or_occupied_output_fails_before_training(tmp_path, capsys, no_training):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert _status(["design", "--output", str(blocker / "sub")]) == 2
    assert "cannot write there" in capsys.readouterr().err
    out = tmp_path / "out"
    out.mkdir()
    (out / "model.pt").write_bytes(b"earlier run")
    assert _status(["design", "--output", str(out)]) == 2
    err = capsys.readouterr().err
    assert "model.pt" in err and "--overwrite" in err
    assert (out / "model.pt").read_bytes() == b"earlier run"


def test_reproduce_arguments_checked(capsys):
    assert _status(["reproduce", "--model-steps", "0"]) == 2
    assert "model-steps" in capsys.readouterr().err


@pytest.mark.parametrize("args, match", [
    (["--recipe", "robust", "--recipe-option", "tuner-data"], "expected KEY=VALUE with KEY one of"),
    (["--recipe", "robust", "--recipe-option", "speed=3"], "expected KEY=VALUE with KEY one of"),
    (["--recipe", "robust", "--recipe-option", "tuner_data=maybe"], "tuner_data: expected true or false, got 'maybe'"),
    (["--recipe", "robust", "--recipe-option", "ensemble=two"], "ensemble: expected int, got 'two'"),
    (["--recipe", "robust", "--recipe-option", "keep_rule=all"], "keep_rule must be 'mean' or 'every'"),
    (["--recipe", "robust", "--recipe-option", "rig_snapshots=0.5,2"], "rig_snapshots must be a tuple of fractions"),
    (["--recipe-option", "tuner_data=true"], "add --recipe robust"),
])
def test_bad_recipe_options_are_clear_errors(args, match, capsys, no_training):
    assert _status(["design", *args]) == 2
    assert match in capsys.readouterr().err


def test_recipe_options_are_typed_by_the_recipe_defaults():
    opts = cli._recipe_options(["tuner-data=yes", "keep_rule=every", "rig_snapshots=0.2", "ensemble=4", "lam=0.01",
                                "hold=zoh"])
    assert opts == {"tuner_data": True, "keep_rule": "every", "rig_snapshots": (0.2,), "ensemble": 4, "lam": 0.01,
                    "hold": "zoh"}
    assert cli._recipe_options(["rig_snapshots="]) == {"rig_snapshots": ()}


def test_recipe_options_reach_design(monkeypatch, tmp_path):
    import anodec
    from anodec.robust import RobustRecipe

    seen = {}

    def capture(rig, **kw):
        seen.update(kw)
        raise KeyboardInterrupt  # stop before any training

    monkeypatch.setattr(anodec, "design", capture)
    with pytest.raises(KeyboardInterrupt):
        cli.main(["design", "--recipe", "robust", "--recipe-option", "tuner_data=true", "--recipe-option", "keep_rule=every",
                  "--out", str(tmp_path / "d"), "--no-progress"])
    assert seen["recipe"] == RobustRecipe(tuner_data=True, keep_rule="every")


def test_a_command_ended_by_sigterm_exits_with_sigterms_status(monkeypatch, capsys):
    """SIGTERM during a command (a design turns it into an interruption named SIGTERM): status 143, not SIGINT's."""
    import anodec.cli as cli
    from anodec.pipeline import DesignInterrupted

    def interrupted(args):
        raise DesignInterrupted("model", "SIGTERM")

    monkeypatch.setattr(cli, "_design", interrupted)
    assert cli.main(["design", "--twin", "1", "--out", "unused", "--model-steps", "10", "--controller-steps", "2"]) == 143
    assert "interrupted by SIGTERM during model" in capsys.readouterr().err

    def ctrl_c(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_design", ctrl_c)
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C itself still ends the process as Ctrl-C does
        cli.main(["design", "--twin", "1", "--out", "unused", "--model-steps", "10", "--controller-steps", "2"])
