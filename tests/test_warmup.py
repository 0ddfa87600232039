"""``anodec warmup`` prepares every kernel entry point that ``design()`` uses (paper and robust recipes).

Run in a subprocess: the entry points this test process already built for other tests must not count.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from anodec.cli import main

CHILD = r"""
import json
import torch
torch.set_num_threads(1)
from anodec import design, kernels
from anodec.plants.suite import make_plant
from anodec.robust import RobustRecipe

def entries():
    kernels._join_prefetch()
    return sorted(f"{k[0]}/{k[1]}/{sig}" for k, fn in kernels._ENTRIES.items() for sig in fn.signatures)

kernels.warmup()
warmed = entries()
design(make_plant("dead_time", 0), seed=0, recipe="paper", model_steps=3, controller_steps=2, trial_duration=1.0, progress=False)
# the robust recipe's batch sizes (16 per step, 24 validation references), tiny step counts
tiny = RobustRecipe(model_steps=3, refit_steps=2, controller_steps=2, retrain_steps=1, pool_size=32)
design(make_plant("dead_time", 0), seed=0, recipe=tiny, trial_duration=1.0, progress=False)
print(json.dumps({"warmed": warmed, "used": entries()}))
"""


def test_warmup_covers_both_recipes():
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["warmed"], "warmup() prepared no entry point"
    missing = sorted(set(r["used"]) - set(r["warmed"]))
    assert not missing, f"design() compiled entry points that warmup() does not prepare: {missing}"


def test_warmup_command(capsys):
    assert main(["warmup"]) == 0
    line = capsys.readouterr().out
    assert "kernel entry points (f32) ready in" in line and "numba cache:" in line
