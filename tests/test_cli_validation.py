"""``python -m anodec design``: arguments and the output folder are checked before any training (issue 12)."""

from __future__ import annotations

import pytest

from anodec import cli


@pytest.fixture
def no_training(monkeypatch):
    import anodec

    def fail(*a, **k):
        raise AssertionError("design() must not start")

    monkeypatch.setattr(anodec, "design", fail)


@pytest.mark.parametrize("args, match", [
    (["--model-steps", "0"], "model-steps"), (["--controller-steps", "-2"], "controller-steps"),
    (["--seed", "-1"], "seed"), (["--seed", "1.5"], "seed"), (["--trial-duration", "nan"], "trial-duration"),
    (["--trial-duration", "0"], "trial-duration"), (["--trial-duration", "abc"], "trial-duration"),
])
def test_bad_arguments_are_clear_errors(args, match, capsys, no_training):
    with pytest.raises(SystemExit) as info:
        cli.main(["design", *args])
    assert info.value.code == 2
    assert match in capsys.readouterr().err


def test_unwritable_or_occupied_output_fails_before_training(tmp_path, no_training):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(SystemExit, match="not writable.*nothing was trained"):
        cli.main(["design", "--output", str(blocker / "sub")])
    out = tmp_path / "out"
    out.mkdir()
    (out / "model.pt").write_bytes(b"earlier run")
    with pytest.raises(SystemExit, match="model.pt exist.*--overwrite"):
        cli.main(["design", "--output", str(out)])
    assert (out / "model.pt").read_bytes() == b"earlier run"


def test_reproduce_arguments_checked(capsys):
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--model-steps", "0"])
    assert "model-steps" in capsys.readouterr().err
