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


# -- issue 30: sizes checked before anything is built, every field typed, PID checkpoints ------------------------
def test_a_sidecar_cannot_make_load_build_a_model_the_weights_do_not_hold(tmp_path, monkeypatch):
    from anodec import checkpoint

    path = save(NeuralODEController(latent_size=5, seed=1), tmp_path / "c")
    built = []
    real = checkpoint._CLASSES["NeuralODEController"]
    monkeypatch.setitem(checkpoint._CLASSES, "NeuralODEController", lambda **kw: built.append(kw) or real(**kw))
    hp = read_sidecar(path)["hyperparameters"]
    _resign(path, hyperparameters={**hp, "latent_size": 900})  # within the bound, not what the weights hold
    with pytest.raises(CheckpointError, match=r"tensor 'A1' has shape \(5, 7\).*latent_size=900 needs 900 rows"):
        load(path)
    for n in (6000, 200000):  # the 817 MiB allocation, and the allocator's RuntimeError
        _resign(path, hyperparameters={**hp, "latent_size": n})
        with pytest.raises(CheckpointError, match=rf"'latent_size' must be an integer from 1 to 1024, got {n}"):
            load(path)
    assert built == []  # refused before anything was built
    _resign(path, hyperparameters=hp)
    assert load(path).latent_size == 5 and len(built) == 1


@pytest.mark.parametrize("field, value, message", [
    ("class", ["NeuralODEModel"], "field 'class' must be one of"),
    ("class", None, "field 'class' must be one of"),
    ("hyperparameters", [1, 2], "field 'hyperparameters' must be an object"),
    ("hyperparameters", {"latent_size": True}, "'latent_size' must be an integer"),
    ("hyperparameters", {"latent_size": "9"}, "'latent_size' must be an integer"),
    ("hyperparameters", {"latent_size": 9.5}, "'latent_size' must be an integer"),
    ("hyperparameters", {"latent_size": 9, "dtype": ["float64"]}, "'dtype' must be"),
    ("seed", "zero", "field 'seed' must be an integer or null"),
    ("seed", 1.5, "field 'seed' must be an integer or null"),
    ("data_hash", 12, "field 'data_hash' must be a string or null"),
    ("dt", "fast", "field 'dt' must be a sample period"),
    ("dt", -0.01, "field 'dt' must be a sample period"),
    ("ranges", [1, 2], "field 'ranges' must be an object of finite numbers"),
    ("ranges", {"u_min": "low"}, "field 'ranges' must be an object of finite numbers"),
    ("extra", 5, "field 'extra' must be an object"),
    ("n_parameters", "many", "field 'n_parameters' must be an integer"),
    ("weights_sha256", None, "weights_sha256"),
])
def test_wrong_types_anywhere_in_the_sidecar_are_checkpoint_errors(tmp_path, field, value, message):
    path = save(NeuralODEModel(seed=1), tmp_path / "m")
    sidecar = path.with_suffix(".json")
    meta = json.loads(sidecar.read_text())
    meta[field] = value
    sidecar.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=message) as info:
        load(path)
    assert str(sidecar) in str(info.value) or str(path) in str(info.value)


def test_deep_and_oversized_sidecars_are_checkpoint_errors(tmp_path):
    from anodec._io import MAX_SIDECAR_BYTES

    path = save(NeuralODEModel(seed=1), tmp_path / "m")
    sidecar = path.with_suffix(".json")
    sidecar.write_text("[" * 100_000 + "]" * 100_000)  # RecursionError in json.loads
    with pytest.raises(CheckpointError, match="nested too deeply"):
        load(path)
    sidecar.write_bytes(b" " * (MAX_SIDECAR_BYTES + 1))
    with pytest.raises(CheckpointError, match="a sidecar is at most"):
        read_sidecar(path)


def test_pid_checkpoints_are_json_only_and_round_trip(tmp_path):
    from anodec.controllers import PID

    pid = PID(kp=1.5, ki=20.0, kd=0.01, u_min=-2.0, u_max=4.0, feedforward=0.5, derivative_filter=0.03,
              anti_windup=False)
    path = save(pid, tmp_path / "pi", seed=4, dt=0.01, extra={"recipe": "robust"})
    assert path.name == "pi.json" and sorted(p.name for p in tmp_path.iterdir()) == ["pi.json"]
    for name in ("pi", "pi.json", "pi.pt"):
        loaded = load(tmp_path / name)
        assert isinstance(loaded, PID) and loaded == pid
    meta = read_sidecar(path)
    assert meta["class"] == "PID" and meta["seed"] == 4 and meta["dt"] == 0.01 and "weights_sha256" not in meta
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        save(PID(), tmp_path / "pi")
    # a PID over a neural checkpoint of that name: refused, or with overwrite=True its .pt goes in the same commit
    save(NeuralODEModel(seed=1), tmp_path / "m")
    with pytest.raises(FileExistsError, match=r"m\.pt: exists"):
        save(PID(), tmp_path / "m")
    save(PID(), tmp_path / "m", overwrite=True)
    assert load(tmp_path / "m") == PID() and not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("change, message", [
    ({"kp": "2"}, "'kp' must be a finite number"),
    ({"ki": None}, "'ki' must be a finite number"),
    ({"anti_windup": 1}, "'anti_windup' must be true or false"),
    ({"u_min": 9.0}, "do not build a PID: u_min must be < u_max"),
    ({"gain": 1.0}, r"unknown \['gain'\]"),
    ({"kd": True}, "'kd' must be a finite number"),
])
def test_bad_pid_checkpoints_are_checkpoint_errors(tmp_path, change, message):
    from anodec.controllers import PID

    path = save(PID(), tmp_path / "pi")
    meta = json.loads(path.read_text())
    meta["hyperparameters"].update(change)
    path.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=message):
        load(path)
