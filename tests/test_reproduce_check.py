"""``anodec reproduce --check``: regenerated result tables against the committed ones (anodec.paper.check)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from anodec.cli import main
from anodec.paper.check import CHECKED, TOLERANCES, CheckError, check_results, committed_reader

FIGURES = Path(__file__).resolve().parents[1] / "figures"


@pytest.fixture
def regenerated(tmp_path) -> Path:
    out = tmp_path / "figures"
    out.mkdir()
    for pattern in CHECKED:
        for path in FIGURES.glob(pattern):
            shutil.copy(path, out / path.name)
    return out


def _edit_csv(path: Path, row: int, column: str, fn) -> None:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    rows[row][column] = fn(rows[row][column])
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


COMMITTED = committed_reader(FIGURES.parent, against=FIGURES)


def test_the_committed_results_pass_against_themselves(regenerated):
    report = check_results(regenerated, COMMITTED)
    assert report.ok and report.identical == report.files and len(report.files) >= 10


def test_a_small_move_of_an_anodec_column_passes_and_is_reported(regenerated):
    _edit_csv(regenerated / "rmse_per_reference.csv", 3, "anodec_rmse", lambda v: f"{float(v) * 1.01:.4f}")
    report = check_results(regenerated, COMMITTED)
    assert report.ok, report.summary()
    assert "rmse_per_reference.csv" in report.summary() and "anodec_rmse" in report.summary()


def test_a_move_beyond_the_tolerance_fails(regenerated):
    tol = TOLERANCES["anodec_rmse"]
    _edit_csv(regenerated / "rmse_setup1.csv", 0, "anodec_rmse", lambda v: f"{float(v) + 2 * max(tol.abs, tol.rel * float(v)):.4f}")
    report = check_results(regenerated, COMMITTED)
    assert not report.ok and report.failures[0].file == "rmse_setup1.csv"


def test_a_changed_winner_fails_even_within_the_tolerance(regenerated):
    path = regenerated / "rmse_per_reference.csv"
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    # the reference where the two controllers are closest: move ANODEC just past the PI
    i = min(range(len(rows)), key=lambda k: abs(float(rows[k]["anodec_rmse"]) - float(rows[k]["pid_rmse"])))
    pid, anodec = float(rows[i]["pid_rmse"]), float(rows[i]["anodec_rmse"])
    flipped = pid + 0.001 if anodec < pid else pid - 0.001
    assert TOLERANCES["anodec_rmse"].allows(anodec, flipped), "the test needs a near tie within the tolerance"
    _edit_csv(path, i, "anodec_rmse", lambda _v: f"{flipped:.4f}")
    report = check_results(regenerated, COMMITTED)
    assert [d.kind for d in report.failures] == ["conclusion"], report.summary()


def test_a_changed_count_and_a_missing_file_fail(regenerated):
    headline = json.loads((regenerated / "headline.json").read_text())
    headline["setup1"]["anodec_wins"] += 1
    (regenerated / "headline.json").write_text(json.dumps(headline, indent=2))
    (regenerated / "table1.csv").unlink()
    report = check_results(regenerated, COMMITTED)
    assert report.missing == ["table1.csv"]
    assert any(d.column == "anodec_wins" and d.kind == "exact" for d in report.failures)
    assert "FAILED" in report.summary()


def test_cli_check_passes_on_the_checkout_and_refuses_a_bad_source(tmp_path, capsys):
    assert main(["reproduce", "--check", "--root", str(FIGURES.parent), "--against", str(FIGURES)]) == 0
    assert "OK" in capsys.readouterr().out
    with pytest.raises(CheckError, match="not a folder"):
        committed_reader(FIGURES.parent, against=tmp_path / "nope")
    with pytest.raises(CheckError, match="git"):
        committed_reader(tmp_path, "HEAD")


def test_the_readme_states_the_tolerances_the_check_uses():
    readme = (FIGURES.parent / "README.md").read_text()
    anodec, pi = TOLERANCES["anodec_rmse"], TOLERANCES["pid_rmse"]
    assert f"{anodec.abs:g}° or {anodec.rel:.0%}".replace("%", " %") in readme
    assert f"{pi.abs:g}° for the PI's" in readme
