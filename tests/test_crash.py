"""Crash-consistent saves (issue 30): kill the savers at many moments, race two savers, finish what a crash left."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

import anodec._io as io_mod
from anodec import checkpoint
from anodec.controllers import NeuralODEController
from anodec.data import (
    Recording,
    RecordingError,
    RecordingExistsError,
    RecordingWriter,
    load_recording,
    save_recording,
)

PROBE = Path(__file__).with_name("crash_probe.py")


def _probe(mode: str, tmp_path: Path, *args: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": str(PROBE.parents[1]) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, str(PROBE), mode, str(tmp_path / "probe"), *args], env=env,
                         capture_output=True, text=True, timeout=600)
    lines = out.stdout.strip().splitlines()
    assert lines, out.stderr[-3000:]
    result = json.loads(lines[-1])
    assert out.returncode == 0 and result["failures"] == [], (result, out.stderr[-3000:])
    return result


@pytest.mark.parametrize("mode", ["save", "writer", "checkpoint"])
def test_kill_at_many_points_leaves_nothing_or_a_complete_unit(mode, tmp_path):
    """SIGKILL before 20 of the file-system calls of a save and after 6 random delays, then 3 two-saver races."""
    result = _probe(mode, tmp_path, "--points", "20", "--delays", "6", "--races", "3", "--rows", "1000")
    outcomes = result["outcomes"]
    assert result["fs_calls"] >= 20 and result["cases"] == 20 + 6 + 3
    # the kills hit both sides of the commit: some left nothing, some a unit that recover() finished
    assert outcomes.get("nothing", 0) > 0 and outcomes.get("recovered", 0) > 0, outcomes
    assert sum(v for k, v in outcomes.items() if k.startswith("race")) == 3


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["save", "writer", "checkpoint"])
def test_kill_and_race_100_runs(mode, tmp_path):
    """The issue's bar: every file-system call of a save, 100 random kill delays and 100 races, all pass."""
    _probe(mode, tmp_path, "--points", "1000", "--delays", "100", "--races", "100", "--rows", "20000")


def _rec(n: int, scale: float = 1.0) -> Recording:
    t = np.arange(n) * 0.01
    return Recording.new({"t": t, "u": scale * np.sin(t), "phi": scale * 0.5 * np.cos(t)}, source="twin", seed=0,
                         param_hash="x", start_time="2025-01-01T00:00:00Z")


def _race(fns) -> list[BaseException | None]:
    barrier = threading.Barrier(len(fns))
    results: list[BaseException | None] = [None] * len(fns)

    def run(i: int) -> None:
        barrier.wait()
        try:
            fns[i]()
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            results[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(fns))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return results


@pytest.mark.parametrize("locks", [True, False], ids=["folder-lock", "hard-link-only"])
def test_two_savers_of_one_stem_exactly_one_wins(tmp_path, monkeypatch, locks):
    if not locks:  # a file system without flock: the exclusive hard link alone must still decide
        monkeypatch.setattr(io_mod, "fcntl", None)
    big, small = _rec(3000), _rec(5, 0.5)
    for i in range(20):
        stem = tmp_path / f"r{i}"
        results = _race([lambda s=stem: save_recording(s, big), lambda s=stem: save_recording(s, small)])
        errors = [r for r in results if r is not None]
        assert len(errors) == 1 and isinstance(errors[0], RecordingExistsError), results
        winner = big if results[0] is None else small
        rec = load_recording(stem)
        np.testing.assert_array_equal(rec.u, load_recording(save_recording(tmp_path / f"ref{i}", winner)).u)
        assert sorted(p.name for p in tmp_path.glob(f"r{i}*")) == [f"r{i}.csv", f"r{i}.json"]
        assert not list(tmp_path.glob(f".r{i}*"))


def test_two_overwriting_savers_leave_one_whole_recording(tmp_path):
    stem = tmp_path / "r"
    save_recording(stem, _rec(10))
    a, b = _rec(2000), _rec(7, 0.5)
    for _ in range(10):
        results = _race([lambda: save_recording(stem, a, overwrite=True), lambda: save_recording(stem, b, overwrite=True)])
        assert results == [None, None]
        assert load_recording(stem).n_samples in (2000, 7)  # CSV and sidecar of one save, never mixed


def test_two_checkpoint_savers_exactly_one_wins(tmp_path):
    big, small = NeuralODEController(latent_size=60, seed=1), NeuralODEController(latent_size=3, seed=2)
    for i in range(20):
        path = tmp_path / f"c{i}"
        results = _race([lambda p=path: checkpoint.save(big, p), lambda p=path: checkpoint.save(small, p)])
        errors = [r for r in results if r is not None]
        assert len(errors) == 1 and type(errors[0]) is FileExistsError, results
        winner = big if results[0] is None else small
        loaded = checkpoint.load(path)
        assert isinstance(loaded, NeuralODEController)
        assert all(torch.equal(p, q) for p, q in zip(loaded.parameters(), winner.parameters()))


# -- what a crash left, step by step --------------------------------------------------------------------------

class _Die(BaseException):
    """Stands for SIGKILL at one point of a save (nothing after it runs)."""


def _die_at(monkeypatch, target: str) -> None:
    """Raise :class:`_Die` when a save links its file ``target`` (a final name or a pending one)."""
    real = io_mod._link

    def link(src, dst):
        if Path(dst).name == target:
            raise _Die
        real(src, dst)

    monkeypatch.setattr(io_mod, "_link", link)


def test_a_save_killed_before_its_sidecar_is_finished_by_the_next_save_or_recover(tmp_path, monkeypatch):
    stem = tmp_path / "trial"
    _die_at(monkeypatch, "trial.json")  # CSV in place, the sidecar still pending
    with pytest.raises(_Die):
        save_recording(stem, _rec(40))
    monkeypatch.undo()
    assert (tmp_path / "trial.csv").exists() and not (tmp_path / "trial.json").exists()
    with pytest.raises(RecordingError, match="interrupted before it was in place.*recover"):
        load_recording(stem)
    rec = load_recording(RecordingWriter.recover(stem))
    assert rec.n_samples == 40 and not rec.meta["interrupted"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial.csv", "trial.json"]
    # the same leftover, finished by the next save instead: which then refuses to overwrite it
    _die_at(monkeypatch, "again.json")
    with pytest.raises(_Die):
        save_recording(tmp_path / "again", _rec(30))
    monkeypatch.undo()
    with pytest.raises(RecordingExistsError, match="refusing to overwrite"):
        save_recording(tmp_path / "again", _rec(5))
    assert load_recording(tmp_path / "again").n_samples == 30


def test_a_save_that_fails_before_it_was_complete_leaves_nothing(tmp_path, monkeypatch):
    _die_at(monkeypatch, ".trial.json.pending")  # the CSV is pending, the sidecar not yet
    with pytest.raises(_Die):
        save_recording(tmp_path / "trial", _rec(40))
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []  # an exception rolls back; a SIGKILL there leaves what follows
    (tmp_path / ".trial.csv.pending").write_bytes(b"t,u,phi\n0,0,0\n")
    (tmp_path / ".trial.json.abc123_z.tmp").write_bytes(b'{"half": ')
    with pytest.raises(RecordingError, match="CSV file not found"):
        load_recording(tmp_path / "trial")
    save_recording(tmp_path / "trial", _rec(8))  # the stem is free; the leftovers go
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial.csv", "trial.json"]


def test_a_writer_killed_while_closing_is_finished_with_its_partial_files_gone(tmp_path, monkeypatch):
    w = RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"source": "rig"}, flush_every=1)
    for k in range(12):
        w.append(k * 0.01, 0.0, 0.0)
    _die_at(monkeypatch, "w.json")
    with pytest.raises(_Die):
        w.close()
    monkeypatch.undo()
    w._fh.close()  # the process is dead: its lock on the partial file is gone
    rec = load_recording(RecordingWriter.recover(tmp_path / "w"))
    assert rec.n_samples == 12 and not rec.meta["interrupted"]  # it was a complete close
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.csv", "w.json"]


def test_a_new_writer_finishes_a_complete_leftover_first(tmp_path, monkeypatch):
    _die_at(monkeypatch, "trial.json")
    with pytest.raises(_Die):
        save_recording(tmp_path / "trial", _rec(20))
    monkeypatch.undo()
    with pytest.raises(RecordingExistsError, match="never replaces"):
        RecordingWriter(tmp_path / "trial", ["t", "u", "phi"], {"source": "rig"})
    assert load_recording(tmp_path / "trial").n_samples == 20


def test_recover_refuses_while_a_writer_records_and_save_refuses_its_stem(tmp_path):
    w = RecordingWriter(tmp_path / "live", ["t", "u", "phi"], {"source": "rig"}, flush_every=1)
    w.append(0.0, 0.0, 0.0)
    with pytest.raises(RecordingExistsError, match="recording to this stem now"):
        RecordingWriter.recover(tmp_path / "live")
    with pytest.raises(RecordingExistsError, match="a RecordingWriter is recording to this stem"):
        save_recording(tmp_path / "live", _rec(3))
    with pytest.raises(RecordingExistsError, match="another RecordingWriter"):
        RecordingWriter(tmp_path / "live", ["t", "u", "phi"], {"source": "rig"})
    w.append(0.01, 0.0, 0.0)
    assert load_recording(w.close()).n_samples == 2


def test_recover_of_a_writer_killed_before_any_row_frees_the_stem_and_says_so(tmp_path):
    w = RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"source": "rig"})
    w._fh.close()  # killed before the first row reached the file
    with pytest.raises(RecordingError, match="no complete row was recorded.*removed.*the stem is free"):
        RecordingWriter.recover(tmp_path / "w")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RecordingError, match="nothing to recover"):
        RecordingWriter.recover(tmp_path / "w")
    assert RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"source": "rig"}).close() is None


def _older_anodec_crash(tmp_path: Path, torn: bool) -> Path:
    """What the previous release left when killed between CSV and sidecar: the CSV and a temporary sidecar."""
    tmp_path.mkdir(exist_ok=True)
    stem = tmp_path / "old"
    save_recording(stem, _rec(25))
    side = (tmp_path / "old.json").read_bytes()
    (tmp_path / "old.json").unlink()
    (tmp_path / ".old.json.k2j4_x9q.tmp").write_bytes(side[: len(side) // 2] if torn else side)
    return stem


def test_an_older_releases_stranded_csv_is_completed_from_its_temporary_sidecar(tmp_path):
    stem = _older_anodec_crash(tmp_path, torn=False)
    with pytest.raises(RecordingError, match="JSON sidecar not found.*incomplete save.*recover"):
        load_recording(stem)
    assert load_recording(RecordingWriter.recover(stem)).n_samples == 25
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv", "old.json"]
    stem = _older_anodec_crash(tmp_path / "again", torn=False)
    with pytest.raises(RecordingExistsError, match="refusing to overwrite"):  # the next save completes it first
        save_recording(stem, _rec(3))
    assert load_recording(stem).n_samples == 25


def test_an_older_releases_stranded_csv_without_metadata_is_set_aside(tmp_path):
    stem = _older_anodec_crash(tmp_path, torn=True)
    csv = (tmp_path / "old.csv").read_bytes()
    with pytest.raises(RecordingExistsError, match="without its sidecar.*recover"):
        save_recording(stem, _rec(3))
    with pytest.warns(UserWarning, match="set aside as old.csv.orphan, the stem is free"):
        with pytest.raises(RecordingError, match="nothing to recover"):
            RecordingWriter.recover(stem)
    assert [p.name for p in tmp_path.iterdir()] == ["old.csv.orphan"]
    assert (tmp_path / "old.csv.orphan").read_bytes() == csv  # kept, marked
    save_recording(stem, _rec(4))


def test_an_older_releases_writer_leftover_beside_its_saved_recording_is_removed(tmp_path):
    w = RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"source": "rig", "start_time": "2025-01-01T00:00:00Z"},
                        flush_every=1)
    for k in range(6):
        w.append(k * 0.01, 0.0, 0.0)
    w._fh.close()
    partial, partial_meta = (tmp_path / "w.partial.csv").read_bytes(), (tmp_path / "w.partial.json").read_bytes()
    w.close()  # saved; now put back what the previous release could leave (killed before removing them)
    (tmp_path / "w.partial.csv").write_bytes(partial)
    (tmp_path / "w.partial.json").write_bytes(partial_meta)
    assert load_recording(RecordingWriter.recover(tmp_path / "w")).n_samples == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.csv", "w.json"]


def test_a_checkpoint_save_killed_before_its_sidecar_is_finished(tmp_path, monkeypatch):
    module = NeuralODEController(latent_size=4, seed=3)
    _die_at(monkeypatch, "c.json")
    with pytest.raises(_Die):
        checkpoint.save(module, tmp_path / "c")
    monkeypatch.undo()
    with pytest.raises(checkpoint.CheckpointError, match="sidecar missing"):
        checkpoint.load(tmp_path / "c")
    assert checkpoint.recover(tmp_path / "c") == "completed"
    assert torch.equal(checkpoint.load(tmp_path / "c").A1, module.A1)  # pyright: ignore[reportAttributeAccessIssue]
    _die_at(monkeypatch, "d.json")
    with pytest.raises(_Die):
        checkpoint.save(module, tmp_path / "d")
    monkeypatch.undo()
    with pytest.raises(FileExistsError):  # the next save finishes it first, then refuses to overwrite it
        checkpoint.save(module, tmp_path / "d")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "c.pt", "d.json", "d.pt"]
