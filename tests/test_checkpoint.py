import json

import pytest
import torch

from anodec import NeuralODEController, NeuralODEModel
from anodec.checkpoint import CheckpointError, load, read_sidecar, save


def test_roundtrip_model_and_controller(tmp_path):
    for module in (NeuralODEModel(seed=3), NeuralODEController(latent_size=4, u_min=-2, u_max=3, seed=4)):
        path = save(module, tmp_path / type(module).__name__, seed=3, data_hash="abc", extra={"steps": 10})
        loaded = load(path)
        assert type(loaded) is type(module)
        for a, b in zip(module.parameters(), loaded.parameters()):
            assert torch.equal(a, b)
        meta = read_sidecar(path)
        assert meta["seed"] == 3 and meta["data_hash"] == "abc" and meta["anodec_version"]
        assert meta["extra"] == {"steps": 10}
    assert load(tmp_path / "NeuralODEController").u_max == 3.0


def test_tampered_weights_are_detected(tmp_path):
    path = save(NeuralODEModel(), tmp_path / "m")
    path.write_bytes(path.read_bytes() + b"x")
    with pytest.raises(CheckpointError, match="does not match the sidecar"):
        load(path)


def test_missing_sidecar_and_unknown_class(tmp_path):
    path = save(NeuralODEModel(), tmp_path / "m")
    sidecar = path.with_suffix(".json")
    meta = json.loads(sidecar.read_text())
    meta["class"] = "Evil"
    sidecar.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="field 'class'"):
        load(path)
    sidecar.unlink()
    with pytest.raises(CheckpointError, match="sidecar missing"):
        load(path)


# -- issue 12: nothing overwritten, every failure a CheckpointError --------------------------------------------
def _resign(path, state=None, **meta_changes):
    """Rewrite the weights (optionally) and fix the sidecar's hash, so only the targeted check fires."""
    import hashlib

    if state is not None:
        torch.save(state, path)
    sidecar = path.with_suffix(".json")
    meta = json.loads(sidecar.read_text())
    meta["weights_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    meta.update(meta_changes)
    sidecar.write_text(json.dumps(meta))


def test_dotted_names_kept_and_nothing_overwritten(tmp_path):
    path = save(NeuralODEModel(seed=1), tmp_path / "run.v2")
    assert path.name == "run.v2.pt" and (tmp_path / "run.v2.json").exists()
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        save(NeuralODEModel(seed=2), tmp_path / "run.v2")
    assert path.read_bytes() == before
    save(NeuralODEModel(seed=2), tmp_path / "run.v2.pt", overwrite=True)
    assert not torch.equal(next(load(tmp_path / "run.v2").parameters()), next(NeuralODEModel(seed=1).parameters()))


def test_missing_hash_is_refused(tmp_path):
    path = save(NeuralODEModel(), tmp_path / "m")
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta["weights_sha256"]
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="weights_sha256"):
        load(path)


def test_wrong_dtype_and_nonfinite_weights_are_refused(tmp_path):
    path = save(NeuralODEModel(), tmp_path / "m")
    state = torch.load(path, weights_only=True)
    name = next(iter(state))
    _resign(path, {k: v.half() if k == name else v for k, v in state.items()})
    with pytest.raises(CheckpointError, match="dtype float16"):
        load(path)
    bad = {k: v.clone() for k, v in state.items()}
    bad[name].view(-1)[0] = float("nan")
    _resign(path, bad)
    with pytest.raises(CheckpointError, match="non-finite"):
        load(path)
    _resign(path, state, hyperparameters={"dtype": "float16"})
    with pytest.raises(CheckpointError, match="dtype"):
        load(path)


@pytest.mark.parametrize("damage", ["garbage", "not a dict", "bad hyperparameters", "sidecar list"])
def test_every_failure_is_a_checkpoint_error(tmp_path, damage):
    path = save(NeuralODEModel(), tmp_path / "m")
    if damage == "garbage":
        path.write_bytes(b"\x80\x04 not a torch file")
        _resign(path)
    elif damage == "not a dict":
        _resign(path, [torch.zeros(3)])
    elif damage == "bad hyperparameters":
        _resign(path, hyperparameters={"no_such_argument": 3})
    else:
        path.with_suffix(".json").write_text("[1, 2]")
    with pytest.raises(CheckpointError):
        load(path)
