"""``sb3_pmc.common.safe_load``: the project's loaders run no code from a model zip, act exactly as
``MADDPG.load``, refuse what they cannot rebuild, check shipped hashes; MADDPG.load names a TD3 zip."""

from __future__ import annotations

import base64
import io
import json
import shutil
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
import torch as th

from sb3_pmc import enjoy as enjoy_command
from sb3_pmc import reproduce as reproduce_command
from sb3_pmc.common.evaluation import resolve_team
from sb3_pmc.common.safe_load import (
    ShippedFileMismatch,
    UnsafeModelError,
    load_maddpg,
    read_data,
    safe_custom_objects,
    sha256_of,
)
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.paper import table3 as reproduce
from sb3_pmc.paper.demo import run_demo
from sb3_pmc.train import cli as train_cli

PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained"
SHIPPED = PRETRAINED / "FugitiveEscape-v0.zip"


def _touch(path: str, value):
    """What unpickling a tampered field runs here: write ``path`` (it could run anything)."""
    Path(path).write_text("code from the zip ran")
    return value


class _Payload:
    def __init__(self, path: Path, value=None) -> None:
        self.path, self.value = str(path), value

    def __reduce__(self):
        return _touch, (self.path, self.value)


def _pickled(obj) -> dict:
    return {":type:": "<class 'object'>", ":serialized:": base64.b64encode(cloudpickle.dumps(obj)).decode()}


def rewrite_zip(src: Path, dst: Path, edit=None, members: dict[str, bytes] | None = None) -> Path:
    """A copy of the model zip ``src`` with ``edit(data)`` applied to its ``data`` JSON and
    ``members`` replaced."""
    with zipfile.ZipFile(src) as z:
        files = {n: z.read(n) for n in z.namelist()}
    data = json.loads(files["data"])
    if edit is not None:
        edit(data)
    files["data"] = json.dumps(data).encode()
    files.update(members or {})
    dst.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(dst, "w") as z:
        for n, b in files.items():
            z.writestr(n, b)
    return dst


@pytest.fixture
def tampered(tmp_path):
    """``(zip, markers)``: the shipped model whose pickled ``lr_schedule`` and ``policy_kwargs``
    write a marker file when unpickled (and otherwise load as the real values)."""
    markers = [tmp_path / "lr_schedule_ran", tmp_path / "policy_kwargs_ran"]
    real_kwargs = safe_custom_objects(read_data(SHIPPED))["policy_kwargs"]

    def edit(data):
        data["lr_schedule"][":serialized:"] = _pickled(_Payload(markers[0]))[":serialized:"]
        data["policy_kwargs"][":serialized:"] = _pickled(_Payload(markers[1], real_kwargs))[":serialized:"]

    return rewrite_zip(SHIPPED, tmp_path / "models" / "FugitiveEscape-v0.zip", edit), markers


def test_a_tampered_zip_runs_no_code_through_demo_evaluate_and_enjoy(tampered, tmp_path):
    from fugitive_escape.config import FugitiveConfig

    path, markers = tampered
    r = run_demo(tmp_path / "demo", 1, path, ("heuristic",), None, replay_steps=2, progress=False)
    shipped = json.loads((PRETRAINED / "model_card.json").read_text())["row"]["team"]  # its row's label
    assert r["rows"][0]["team"] == shipped
    label, model = resolve_team(str(path), FugitiveConfig.from_kwargs(), 0)  # evaluate's loader
    assert label == shipped and model.n_agents == 6
    assert enjoy_command.main(["-f", str(path.parent), "--no-render", "-n", "3"]) == [None]
    assert not any(m.exists() for m in markers)
    # the test can fail: SB3's own load runs both payloads, and the model still works
    plain = MADDPG.load(path, device="cpu")
    assert all(m.exists() for m in markers)
    assert plain.policy_kwargs["net_arch"] == {"pi": [64, 64], "qf": [64, 64, 64]}


def test_the_safe_loader_never_unpickles_a_field(monkeypatch):
    import stable_baselines3.common.save_util as save_util

    def refuse(*_):
        raise AssertionError("a field was unpickled")

    monkeypatch.setattr(save_util.cloudpickle, "loads", refuse)
    assert load_maddpg(SHIPPED, device="cpu").n_agents == 6
    with pytest.raises(AssertionError, match="unpickled"):
        MADDPG.load(SHIPPED, device="cpu")


def test_weights_that_are_not_plain_tensors_are_refused(tmp_path):
    marker = tmp_path / "weights_ran"
    buf = io.BytesIO()
    th.save({"x": _Payload(marker)}, buf)
    path = rewrite_zip(SHIPPED, tmp_path / "m.zip", members={"pytorch_variables.pth": buf.getvalue()})
    with pytest.raises(UnsafeModelError, match=r"weights file \(\*\.pth\) holds more than tensors"):
        load_maddpg(path, device="cpu")
    assert not marker.exists()


def test_a_safely_loaded_shipped_model_acts_exactly_as_maddpg_load():
    venv = make_parallel_vec_env(n_copies=2, seed=3)
    obs = [venv.reset()]
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs.append(venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))[0])
    venv.close()
    obs = np.concatenate(obs)
    safe, plain = load_maddpg(SHIPPED, device="cpu"), MADDPG.load(SHIPPED, device="cpu")
    np.testing.assert_array_equal(
        safe.predict(obs, deterministic=True)[0], plain.predict(obs, deterministic=True)[0]
    )
    a, b = safe.policy.state_dict(), plain.policy.state_dict()
    assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)
    assert safe.observation_space == plain.observation_space and safe.action_space == plain.action_space
    assert safe.train_freq == plain.train_freq and safe.lr_schedule(0.3) == plain.lr_schedule(0.3)
    assert repr(safe.action_noise) == repr(getattr(plain.action_noise, "base_noise", plain.action_noise))
    assert safe.policy_class is plain.policy_class and safe.replay_buffer_class is plain.replay_buffer_class


def test_a_safely_loaded_model_trains_on(tmp_path):
    from stable_baselines3.common.noise import NormalActionNoise

    from sb3_pmc.zoo.config import LinearSchedule

    venv = make_parallel_vec_env(n_copies=1, env_kwargs={"max_timesteps": 30}, seed=0)
    noise = NormalActionNoise(mean=np.zeros(2), sigma=np.full(2, 0.3))
    model = MADDPG(
        "MlpPolicy", venv, learning_rate=LinearSchedule(1e-3), buffer_size=2000, learning_starts=60,
        batch_size=16, train_freq=(2, "step"), action_noise=noise, policy_kwargs={"net_arch": [8]}, seed=0,
    )  # fmt: skip
    model.save(tmp_path / "m.zip")
    loaded = load_maddpg(tmp_path / "m.zip", env=venv, device="cpu")
    assert loaded.train_freq == model.train_freq and loaded.lr_schedule(0.5) == pytest.approx(5e-4)
    assert repr(loaded.action_noise) == repr(noise)
    loaded.learn(150)
    assert loaded.num_timesteps >= 150 and loaded._n_updates > 0
    venv.close()


def test_a_td3_zip_is_named_as_such_by_maddpg_load_and_the_safe_loader(tmp_path):
    from stable_baselines3 import TD3

    TD3("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [4]}, buffer_size=10).save(
        tmp_path / "td3.zip"
    )
    message = r"td3\.zip is a TD3 model, not a MADDPG one \(no n_agents field\); load it with stable_baselines3\.TD3\.load"
    with pytest.raises(ValueError, match=message):
        MADDPG.load(tmp_path / "td3.zip")
    with pytest.raises(ValueError, match=message):
        load_maddpg(tmp_path / "td3.zip")


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda d: d.update(mystery=_pickled(1)), r"'mystery' \(<class 'object'>\) is a pickled field this loader does not know"),
        (lambda d: d["policy_kwargs"].update(activation_fn="<class 'subprocess.Popen'>"), r"policy_kwargs\['activation_fn'\]"),
        (lambda d: d["policy_kwargs"].update(features_extractor_class="<class 'x.Evil'>"), r"features_extractor_class"),
        (lambda d: d["policy_kwargs"].update(net_arch="[64, PosixPath('x')]"), r"policy_kwargs\['net_arch'\] is stored as"),
        (lambda d: d["policy_class"].update({":serialized:": _pickled(dict)[":serialized:"]}), r"'policy_class' is .*not MADDPGPolicy"),
        (lambda d: d["train_freq"].update({":serialized:": _pickled((8, "step"))[":serialized:"]}), r"train_freq="),
        (lambda d: d["action_space"].update(low="[-1. ... -1.]"), r"action_space.low is stored as a shortened repr"),
    ],
)  # fmt: skip
def test_what_the_loader_cannot_rebuild_is_refused_by_name(tmp_path, edit, pattern):
    path = rewrite_zip(SHIPPED, tmp_path / "m.zip", edit)
    with pytest.raises(UnsafeModelError, match=pattern):
        load_maddpg(path, device="cpu")


def test_a_field_the_loader_refuses_can_be_given_by_the_caller(tmp_path):
    real = safe_custom_objects(read_data(SHIPPED))
    path = rewrite_zip(
        SHIPPED, tmp_path / "m.zip", lambda d: d["policy_kwargs"].update(activation_fn="<class 'x.Mine'>")
    )
    model = load_maddpg(path, custom_objects={"policy_kwargs": real["policy_kwargs"]}, train_freq=4)
    assert model.policy_kwargs["activation_fn"] is th.nn.ReLU and model.train_freq.frequency == 4


def test_a_space_the_json_cannot_rebuild_comes_from_the_env(tmp_path):
    path = rewrite_zip(
        SHIPPED, tmp_path / "m.zip", lambda d: d["observation_space"].update(low="[0. ... 0.]")
    )
    venv = make_parallel_vec_env(n_copies=1, seed=0)
    assert load_maddpg(path, env=venv, device="cpu").observation_space == venv.observation_space
    venv.close()


def test_every_class_a_zoo_config_may_name_is_allowed():
    from sb3_pmc.common.safe_load import _ALLOWED_POLICY_CLASSES
    from sb3_pmc.zoo.config import ALLOWED_CLASSES, resolve_class

    keys = {
        "activation": "activation_fn",
        "optimizer": "optimizer_class",
        "features_extractor": "features_extractor_class",
    }
    for dotted, group in ALLOWED_CLASSES.items():
        if group in keys:
            cls = resolve_class(dotted, "test")
            assert f"{cls.__module__}.{cls.__qualname__}" in _ALLOWED_POLICY_CLASSES[keys[group]], dotted


@pytest.fixture
def shipped_copy(tmp_path):
    """A copy of ``pretrained/`` (models, filter, card)."""
    ship = tmp_path / "pretrained"
    ship.mkdir()
    for p in PRETRAINED.iterdir():
        if p.is_file():
            shutil.copy(p, ship)
    return ship


def test_a_swapped_shipped_model_is_refused_until_its_hash_is_re_recorded(shipped_copy):
    from fugitive_escape.config import FugitiveConfig

    model = shipped_copy / "FugitiveEscape-v0.zip"
    expected = sha256_of(model)
    shutil.copy(shipped_copy / "FugitiveEscape-v0_seed2000.zip", model)  # a valid zip, not the listed one
    actual = sha256_of(model)
    message = rf"FugitiveEscape-v0\.zip is not the file .* sha256 expected {expected}, got {actual}\..*--rehash-shipped"
    with pytest.raises(ShippedFileMismatch, match=message):
        load_maddpg(model)
    with pytest.raises(ShippedFileMismatch, match=message):
        resolve_team(str(model), FugitiveConfig.from_kwargs(), 0)
    with pytest.raises(ShippedFileMismatch, match=message):
        enjoy_command.main(["-f", str(shipped_copy), "--no-render", "-n", "1"])
    for path in (model, shipped_copy / "FugitiveEscape-v0"):  # SB3's load too ("x" is "x.zip")
        with pytest.raises(ShippedFileMismatch, match=message):
            MADDPG.load(path)
    # -i: one line, before any env is built
    with pytest.raises(SystemExit) as exit_:
        train_cli(["--env", "FugitiveEscape-v0-BaseObs", "-i", str(model), "-f", str(shipped_copy / "logs")])
    assert exit_.value.code == 2
    written = reproduce.rehash_shipped(shipped_copy)
    assert sorted(Path(w).name for w in written) == ["MODEL_CARD.md", "model_card.json"]
    card = json.loads((shipped_copy / "model_card.json").read_text())
    assert card["sha256"]["FugitiveEscape-v0.zip"] == actual and "command" in card["sha256_provenance"]
    assert actual in (shipped_copy / "MODEL_CARD.md").read_text()
    assert load_maddpg(model, device="cpu").n_agents == 6


def test_rehash_shipped_names_a_folder_without_a_card(tmp_path, capsys):
    with pytest.raises(SystemExit):
        reproduce_command.main(["--rehash-shipped", str(tmp_path)])
    assert "no model card" in capsys.readouterr().err
