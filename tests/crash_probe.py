"""Kill savers at many moments and race two savers; check what is left (run as a script).

Used by ``tests/test_crash.py``. ``python tests/crash_probe.py MODE FOLDER [--points N] [--delays N] [--rows N]
[--races N] [--seed S]`` with ``MODE`` one of ``save`` (:func:`anodec.data.save_recording`), ``writer``
(:class:`anodec.data.RecordingWriter`), ``checkpoint`` (:func:`anodec.checkpoint.save`). It forks one child per case:

- *kill points*: the child is killed (``SIGKILL``, by itself) just before its k-th call of ``os.link``,
  ``os.replace``, ``os.unlink``, ``os.fsync``, ``os.chmod`` or ``os.open``, for ``--points`` values of k spread
  over every call a complete save makes (all of them when there are fewer);
- *kill delays*: the child saves from the start and is killed after a seeded random delay within the time a
  save takes;
- *races*: two children wait on one pipe (the barrier) and save different contents under one name.

After each kill the name must hold nothing, a complete unit equal to what was saved (for the writer: an
interrupted prefix of it), or something ``recover()`` completes; after ``recover()`` nothing else may be left
in the folder. After each race exactly one child saved, the other got the documented error, and the unit
loads as the winner's. Prints one JSON line: ``{"cases": n, "outcomes": {...}, "failures": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import random
import signal
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from anodec import data  # noqa: E402

Recording, RecordingError, RecordingExistsError = data.Recording, data.RecordingError, data.RecordingExistsError
RecordingWriter, load_recording, save_recording = data.RecordingWriter, data.load_recording, data.save_recording

OPS = ("link", "replace", "unlink", "fsync", "chmod", "open")
COLUMNS = ["t", "u", "phi"]
META = {"source": "twin", "seed": 0, "param_hash": "probe", "start_time": "2025-01-01T00:00:00Z"}


def _recording(rows: int, scale: float = 1.0) -> Recording:
    t = np.arange(rows) * 0.01
    return Recording.new({"t": t, "u": scale * 3 * np.sin(t), "phi": scale * 0.5 * np.cos(t)}, **META)


def _arm(kill_at: int | None) -> list[int]:
    """Count (and, at call ``kill_at``, die before) the file-system calls a save makes."""
    count = [0]
    for name in OPS:
        orig = getattr(os, name)

        def wrapped(*args, _orig=orig, **kwargs):
            if count[0] == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            count[0] += 1
            return _orig(*args, **kwargs)

        setattr(os, name, wrapped)
    return count


class Probe:
    def __init__(self, mode: str, rows: int) -> None:
        self.mode, self.rows = mode, rows
        if mode == "checkpoint":
            import torch

            from anodec.controllers import NeuralODEController

            torch.set_num_threads(1)
            # big enough that writing it takes a while (latent 400: ~1.3 MB of weights)
            self.module = NeuralODEController(latent_size=max(2, rows // 50), seed=1)
            self.other = NeuralODEController(latent_size=max(2, rows // 50), seed=2)
        else:  # the racers save as much, so either may win
            self.rec = _recording(rows)
            self.other = _recording(rows, scale=0.5)

    # -- what a child does
    def save(self, stem: pathlib.Path, which: str = "main") -> None:
        if self.mode == "save":
            save_recording(stem, self.rec if which == "main" else self.other)
        elif self.mode == "writer":
            rec = self.rec if which == "main" else self.other
            n = rec.n_samples
            with RecordingWriter(stem, COLUMNS, META, expected_rows=n, flush_every=50) as w:
                for k in range(n):
                    w.append(*(float(rec.columns[c][k]) for c in COLUMNS))
        else:
            from anodec import checkpoint

            checkpoint.save(self.module if which == "main" else self.other, stem)

    # -- what is left
    def files(self, folder: pathlib.Path) -> list[str]:
        return sorted(p.name for p in folder.iterdir())

    def complete_names(self, stem: pathlib.Path) -> list[str]:
        ext = (".pt", ".json") if self.mode == "checkpoint" else (".csv", ".json")
        return sorted(stem.name + e for e in ext)

    def load(self, stem: pathlib.Path):
        if self.mode == "checkpoint":
            from anodec import checkpoint

            return checkpoint.load(stem)
        return load_recording(stem)

    def recover(self, stem: pathlib.Path) -> str:
        if self.mode == "checkpoint":
            from anodec import checkpoint

            return str(checkpoint.recover(stem))
        try:
            RecordingWriter.recover(stem)
        except RecordingError as exc:
            if isinstance(exc, RecordingExistsError):
                raise
            return "nothing: " + str(exc).split(": ", 1)[1][:40]
        return "recovered"

    def same(self, loaded, which: str, ref) -> str | None:
        """None when ``loaded`` is (for the writer: an interrupted prefix of) what ``which`` saved."""
        if self.mode == "checkpoint":
            import torch

            want = (self.module if which == "main" else self.other).state_dict()
            got = loaded.state_dict()
            if want.keys() != got.keys() or not all(torch.equal(want[k], got[k]) for k in want):
                return "weights differ"
            return None
        n = loaded.n_samples
        full = ref[which]
        if n > full.n_samples or (self.mode != "writer" and n != full.n_samples):
            return f"{n} rows, saved {full.n_samples}"
        for c in COLUMNS:
            if not np.array_equal(loaded.columns[c], full.columns[c][:n]):
                return f"column {c} differs"
        if n < full.n_samples and not loaded.meta["interrupted"]:
            return "a short recording not marked interrupted"
        return None

    def check_after_kill(self, folder: pathlib.Path, stem: pathlib.Path, ref) -> tuple[str, str | None]:
        """(outcome, failure or None) for what a killed save left in ``folder``."""
        complete = False
        try:
            loaded = self.load(stem)
        except (RecordingError, ValueError) as exc:
            if self.mode == "checkpoint" and type(exc).__name__ != "CheckpointError":
                return "error", f"load raised {type(exc).__name__}: {exc}"
        except Exception as exc:  # noqa: BLE001 - anything else is a failure of the invariant
            return "error", f"load raised {type(exc).__name__}: {exc}"
        else:
            complete = True
            bad = self.same(loaded, "main", ref)
            if bad:
                return "complete", f"loaded, but {bad}"
        try:
            how = self.recover(stem)
        except Exception as exc:  # noqa: BLE001
            return "error", f"recover raised {type(exc).__name__}: {exc}"
        left = self.files(folder)
        if left == self.complete_names(stem):
            try:
                loaded = self.load(stem)
            except Exception as exc:  # noqa: BLE001
                return "error", f"after recover ({how}) load raised {type(exc).__name__}: {exc}"
            bad = self.same(loaded, "main", ref)
            if bad:
                return "recovered", f"after recover ({how}): {bad}"
            return ("complete" if complete else "recovered"), None
        if left:
            return "error", f"after recover ({how}) the folder holds {left}"
        if complete:
            return "error", "a complete unit vanished in recover"
        return "nothing", None


def _fork(fn) -> int:
    pid = os.fork()
    if pid == 0:  # the child
        code = 0
        try:
            fn()
        except RecordingExistsError:
            code = 3
        except FileExistsError:
            code = 3
        except BaseException:  # noqa: BLE001
            import traceback

            traceback.print_exc()
            code = 1
        os._exit(code)
    return pid


def _status(pid: int) -> str:
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        return "killed" if os.WTERMSIG(status) == signal.SIGKILL else f"signal {os.WTERMSIG(status)}"
    return {0: "saved", 3: "refused"}.get(os.WEXITSTATUS(status), f"exit {os.WEXITSTATUS(status)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mode", choices=["save", "writer", "checkpoint"])
    ap.add_argument("folder", type=pathlib.Path)
    ap.add_argument("--points", type=int, default=25, help="kill points (file-system calls)")
    ap.add_argument("--delays", type=int, default=10, help="kills after a random delay")
    ap.add_argument("--races", type=int, default=5, help="two-saver races")
    ap.add_argument("--rows", type=int, default=20000, help="rows of the recording (checkpoint: latent = rows/50)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    probe = Probe(args.mode, args.rows)
    root = args.folder
    root.mkdir(parents=True, exist_ok=True)
    outcomes: dict[str, int] = {}
    failures: list[str] = []

    ref = {}
    for which in ("main", "other"):  # what a save that is not killed leaves
        folder = root / f"ref-{which}"
        folder.mkdir()
        probe.save(folder / "unit", which)
        ref[which] = probe.load(folder / "unit")

    count_folder = root / "count"
    count_folder.mkdir()
    t0 = time.perf_counter()

    def counted() -> None:
        count = _arm(None)
        probe.save(count_folder / "unit")
        n = count[0]
        (count_folder / "count.txt").write_text(str(n))

    pid = _fork(counted)
    status = _status(pid)
    save_s = time.perf_counter() - t0
    total = int((count_folder / "count.txt").read_text()) if status == "saved" else 0
    if not total:
        failures.append(f"counting run: {status}")
    points = sorted({round(i * (total - 1) / max(1, args.points - 1)) for i in range(args.points)}) if total else []

    rng = random.Random(args.seed)
    cases = [("point", k) for k in points] + [("delay", rng.uniform(0.0, 1.1 * save_s)) for _ in range(args.delays)]
    for i, (kind, at) in enumerate(cases):
        folder = root / f"kill-{i}"
        folder.mkdir()
        stem = folder / "unit"
        if kind == "point":
            pid = _fork(lambda at=at, stem=stem: (_arm(int(at)), probe.save(stem)))
        else:
            pid = _fork(lambda stem=stem: probe.save(stem))
            time.sleep(at)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:  # pragma: no cover - already gone
                pass
        status = _status(pid)
        if status not in ("killed", "saved"):
            failures.append(f"{kind} {at}: child {status}")
            continue
        outcome, bad = probe.check_after_kill(folder, stem, ref)
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        if bad:
            failures.append(f"{kind} {at:.4g} ({status}): {bad}")

    for i in range(args.races):
        folder = root / f"race-{i}"
        folder.mkdir()
        stem = folder / "unit"
        r, w = os.pipe()

        def racer(which: str, r: int = r, w: int = w, stem: pathlib.Path = stem) -> None:
            os.close(w)
            os.read(r, 1)  # the barrier: both start when the parent writes
            probe.save(stem, which)

        pids = {which: _fork(lambda which=which: racer(which)) for which in ("main", "other")}
        os.close(r)
        time.sleep(0.05)
        os.write(w, b"go")
        os.close(w)
        results = {which: _status(p) for which, p in pids.items()}
        winners = [which for which, s in results.items() if s == "saved"]
        if sorted(results.values()) != ["refused", "saved"]:
            failures.append(f"race {i}: {results} (want one saved, one refused)")
            continue
        outcomes["race " + winners[0]] = outcomes.get("race " + winners[0], 0) + 1
        try:
            bad = probe.same(probe.load(stem), winners[0], ref)
        except Exception as exc:  # noqa: BLE001
            bad = f"load raised {type(exc).__name__}: {exc}"
        if bad or probe.files(folder) != probe.complete_names(stem):
            failures.append(f"race {i}: winner {winners[0]}: {bad or probe.files(folder)}")

    print(json.dumps({"mode": args.mode, "cases": len(cases) + args.races, "fs_calls": total,
                      "save_s": round(save_s, 3), "outcomes": outcomes, "failures": failures}))
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
