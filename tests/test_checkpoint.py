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
