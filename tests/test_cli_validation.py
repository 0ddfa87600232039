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
