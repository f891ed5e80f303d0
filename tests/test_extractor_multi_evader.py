"""The filter features extractor on several evaders (``n_evaders > 1``).

Covers: one evader builds the extractor of before (commit 1da5335's outputs, the floats to
rounding, ``tests/extractor_one_evader_reference.py``); with several, the one-evader filter
runs on each evader's one-evader view and the features, names and compact critic input are
the one-evader extractor's pieces per evader, in evader order; the prior action follows the
balanced assignment of searchers to evaders, the same split in every row; checkpoints of
another layout are still refused; a MADDPG run with the residual prior trains, saves and
loads without the filter file, from Python and from the YAML.
"""

from __future__ import annotations

import json
import pathlib

import gymnasium
import numpy as np
import pytest
import torch
from extractor_one_evader_reference import CASES, reference

from fugitive_escape import FugitiveConfig, ObservationLayout
from fugitive_escape.observation import DETECTION_RECORD
from sb3_pmc.common.assignment import assign, balanced_assignments
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.features.extractors import (
    GAUSSIAN_FEATURES,
    FilterFeaturesExtractor,
    observation_variant_kwargs,
)
from sb3_pmc.filters import FilterCheckpointError, PMCFilter, load_filter
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.zoo.experiment import agent_max_speeds

REFERENCE = pathlib.Path(__file__).parent / "data" / "extractor_one_evader_reference"
MAX_T = 30
BOUNDED = {"append_last_detection": True, "offset_unit": 50.0, "prior_action": "top_gaussian"}
K = 8  # the filter's Gaussians


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _env_kwargs(n_evaders: int) -> dict:
    return {"max_timesteps": MAX_T, "n_evaders": n_evaders}


def _one_evader_layout(**changes) -> ObservationLayout:
    return ObservationLayout.for_config(FugitiveConfig(**{"max_timesteps": MAX_T, **changes}))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> str:
    """A one-evader PMC filter with random weights whose top means differ between evaders
    and split the team unevenly (an untrained one puts every mean at 0)."""
    torch.manual_seed(1)
    model = PMCFilter(_one_evader_layout(), hidden=8, means="sigmoid")
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 1.0)
    path = tmp_path_factory.mktemp("filter") / "pmc.pt"
    model.save(path)
    return str(path)


def _episode(n_evaders: int, steps: int = 6) -> tuple[ObservationLayout, list[str], torch.Tensor]:
    """The layout, the agents and ``(steps + 1, 6, D)`` joint observations of one env copy."""
    venv = make_parallel_vec_env(n_copies=1, env_kwargs=_env_kwargs(n_evaders), seed=0)
    rng = np.random.default_rng(0)
    try:
        rows = [venv.reset()]
        for _ in range(steps):
            obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
            rows.append(obs)
        return venv.layout, list(venv.possible_agents), torch.as_tensor(np.stack(rows))
    finally:
        venv.close()


def _extractor(layout: ObservationLayout, checkpoint: str, agents: list[str], n_evaders: int, **options):
    if options.get("prior_action"):
        options["agent_speeds"] = agent_max_speeds(_env_kwargs(n_evaders), agents)
    space = gymnasium.spaces.Box(layout.low, layout.high, dtype=np.float32)
    return FilterFeaturesExtractor(
        space, **observation_variant_kwargs("filter", layout, checkpoint, **options)
    )


# -- one evader: the extractor of before ------------------------------------------------------
@pytest.fixture(scope="module")
def one_evader_records(tmp_path_factory) -> tuple[dict, dict]:
    return reference(str(tmp_path_factory.mktemp("reference")))


@pytest.mark.parametrize("case", [name for name, _ in CASES])
def test_one_evader_features_critic_inputs_names_and_kwargs_are_those_of_before(one_evader_records, case):
    """Every output against commit 1da5335's: names, kwargs and keys exactly, the float
    outputs to rounding (two CPU kinds round them differently in the last bits)."""
    exact, arrays = one_evader_records
    assert exact[case] == json.loads(REFERENCE.with_suffix(".json").read_text())["cases"][case]
    with np.load(REFERENCE.with_suffix(".npz")) as expected:
        names = sorted(k for k in expected.files if k.startswith(f"{case}/"))
        assert names == sorted(k for k in arrays if k.startswith(f"{case}/"))
        for name in names:
            assert arrays[name].shape == expected[name].shape, name
            np.testing.assert_allclose(arrays[name], expected[name], rtol=1e-5, atol=1e-6, err_msg=name)


# -- several evaders: each evader's view, in evader order -------------------------------------
@pytest.mark.parametrize("n_evaders", [2, 3])
def test_features_are_each_evaders_one_evader_features_in_evader_order(checkpoint, n_evaders):
    layout, agents, joint = _episode(n_evaders)
    one_layout = layout.single_evader_layout()
    assert one_layout == _one_evader_layout()
    options = {"append_last_detection": True, "offset_unit": 50.0}
    fx = _extractor(layout, checkpoint, agents, n_evaders, **options)
    one = _extractor(one_layout, checkpoint, agents, 1, **options)
    obs = joint.reshape(-1, layout.size)
    features = fx(obs)
    base, one_base, g = layout.base_size, one_layout.base_size, len(GAUSSIAN_FEATURES) * K
    assert fx.features_dim == base + n_evaders * (g + 6) == features.shape[1] == len(fx.feature_names)
    torch.testing.assert_close(features[:, :base], obs[:, layout.base_slice], rtol=0, atol=0)
    for e in range(n_evaders):
        theirs = one(layout.single_evader_view(obs, e))
        ours = features[:, base + e * g : base + (e + 1) * g]
        torch.testing.assert_close(ours, theirs[:, one_base : one_base + g], rtol=1e-6, atol=1e-7)
        record = features[:, base + n_evaders * g + 6 * e : base + n_evaders * g + 6 * (e + 1)]
        torch.testing.assert_close(record, theirs[:, one_base + g :], rtol=1e-6, atol=1e-7)
    # forward_joint: the filter once per copy, the same features
    torch.testing.assert_close(
        fx.forward_joint(joint), features.view(joint.shape[0], 6, -1), rtol=1e-6, atol=1e-6
    )
    names = fx.feature_names
    assert names[:base] == [n for n in one.feature_names[: one_base - 1]] + [
        f"detected_now[{e}]" for e in range(n_evaders)
    ]
    assert names[base : base + 5] == [f"e0.g0.{p}" for p in GAUSSIAN_FEATURES]
    assert names[base + g] == "e1.g0.lambda"
    assert names[base + n_evaders * g :] == [
        n for e in range(n_evaders) for n in (*(f"last_detection_{e}.{p}" for p in DETECTION_RECORD),
                                              f"time_since_detection_{e}")
    ]  # fmt: skip


@pytest.mark.parametrize("n_evaders", [2, 3])
def test_the_compact_critic_input_is_each_evaders_one_evader_critic_input(checkpoint, n_evaders):
    layout, agents, joint = _episode(n_evaders)
    one_layout = layout.single_evader_layout()
    fx = _extractor(layout, checkpoint, agents, n_evaders, **BOUNDED)
    one = _extractor(one_layout, checkpoint, agents, 1, **BOUNDED)
    b, a = joint.shape[:2]
    critic = fx.critic_input(joint)
    assert critic.shape == (b, fx.critic_input_dim(a))
    pieces = [one.critic_input(layout.single_evader_view(joint, e)) for e in range(n_evaders)]
    head, hideouts = 1 + 2 * a, 2 * layout.n_known_hideouts  # time and positions; offsets
    mix, rec = len(GAUSSIAN_FEATURES) * K, 6
    tail = head + a + hideouts  # the one-evader input: ..., detected_now (A), hideouts, then its own
    split = [tail, mix, rec, 2 * a, 2 * a]
    parts = [torch.split(p, split, dim=1) for p in pieces]
    expected = torch.cat(
        [
            pieces[0][:, :head],
            joint[:, :, layout["detected_now"]].flatten(1),
            pieces[0][:, head + a : tail],
            *(p[1] for p in parts),
            *(p[2] for p in parts),
            torch.stack([p[3].view(b, a, 2) for p in parts], 2).flatten(1),
            torch.stack([p[4].view(b, a, 2) for p in parts], 2).flatten(1),
        ],
        dim=1,
    )
    torch.testing.assert_close(critic, expected, rtol=1e-6, atol=1e-7)


# -- the prior action: toward the evader of the balanced assignment ---------------------------
@pytest.mark.parametrize("n_evaders", [2, 3])
def test_the_prior_action_heads_for_the_evader_the_balanced_assignment_gives(checkpoint, n_evaders):
    layout, agents, joint = _episode(n_evaders, steps=0)
    obs = joint[0]  # one copy: every searcher's row
    fx = _extractor(layout, checkpoint, agents, n_evaders, **BOUNDED)
    one = _extractor(layout.single_evader_layout(), checkpoint, agents, 1, **BOUNDED)
    tops = fx._evader_mixtures(obs)[1][:, :, 0]
    split = fx.evader_assignment(obs, tops).numpy()
    assert (split == split[0]).all()  # every row computes the same split
    # the reference: assign on numpy costs from every searcher's own position
    model = load_filter(checkpoint)
    top_cells = []
    for e in range(n_evaders):
        mixture = model.predict(layout.single_evader_view(obs, e)[:1])
        top_cells.append(mixture.means[0, mixture.weights[0].argmax()].numpy() * layout.map_size)
    own = obs[:, layout["own_position"]].numpy().astype(np.float64) * layout.map_size
    cost = np.linalg.norm(own[:, None] - np.asarray(top_cells, dtype=np.float64)[None], axis=-1)
    np.testing.assert_array_equal(split[0], assign(cost))
    assert not np.array_equal(split[0], balanced_assignments(6, n_evaders)[0])  # not the tie-break
    # each row: the one-evader prior action toward its own evader's top Gaussian
    prior = fx.prior_actions(fx(obs))
    for i, e in enumerate(split[0]):
        theirs = one.prior_actions(one(layout.single_evader_view(obs, int(e))))[i]
        torch.testing.assert_close(prior[i], theirs, rtol=1e-6, atol=1e-7)


# -- refusals --------------------------------------------------------------------------------
def test_a_filter_of_another_layout_is_refused_on_several_evaders(tmp_path, checkpoint):
    layout, _, _ = _episode(2, steps=0)
    other = tmp_path / "other.pt"
    PMCFilter(_one_evader_layout(n_known_hideouts=2), hidden=8).save(other)
    with pytest.raises(FilterCheckpointError, match="reads each evader's one-evader view"):
        observation_variant_kwargs("filter", layout, str(other))
    # a saved model's spec (the file gone): another one-evader layout, or the env's own
    # two-evader layout (not what the one-evader views are), is refused too
    space = gymnasium.spaces.Box(layout.low, layout.high, dtype=np.float32)
    kwargs = observation_variant_kwargs("filter", layout, checkpoint)
    for wrong in (_one_evader_layout(max_timesteps=99), layout):
        bad = {**kwargs, "filter_checkpoint": str(tmp_path / "gone.pt")}
        bad["filter_spec"] = {**kwargs["filter_spec"], "layout": wrong.to_dict()}
        with pytest.raises(FilterCheckpointError, match=r"filter_spec was recorded with .* one-evader view"):
            FilterFeaturesExtractor(space, **bad)
    fx = FilterFeaturesExtractor(space, **kwargs)
    with pytest.raises(ValueError, match="online_filter fits the filter on one evader's true position"):
        fx.trainable_filter()
    # the "detections" variant reads one evader's fields: a one-line refusal, not a KeyError
    refusal = "'detections' observation variant reads one evader's detection fields; this env has 2 evaders"
    with pytest.raises(ValueError, match=refusal):
        observation_variant_kwargs("detections", layout)
    with pytest.raises(ValueError, match=refusal):
        FilterFeaturesExtractor(space, layout=layout.to_dict(), variant="detections")
    assert (
        FilterFeaturesExtractor(space, **observation_variant_kwargs("base", layout)).features_dim
        == layout.base_size
    )


# -- MADDPG end to end ----------------------------------------------------------------------
def test_maddpg_with_the_residual_prior_trains_saves_and_loads_without_the_filter_file(tmp_path, checkpoint):
    ckpt = tmp_path / "pmc.pt"
    ckpt.write_bytes(pathlib.Path(checkpoint).read_bytes())
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=_env_kwargs(2), seed=0)
    fx_kwargs = observation_variant_kwargs(
        "filter", venv.layout, str(ckpt), **BOUNDED, agent_speeds=agent_max_speeds(_env_kwargs(2), venv.possible_agents)
    )  # fmt: skip
    policy_kwargs = {
        "net_arch": [16, 16],
        "features_extractor_class": FilterFeaturesExtractor,
        "features_extractor_kwargs": fx_kwargs,
        "critic_input": "compact",
        "residual_scale": 0.2,
        "residual_squash": "disc_st",
    }
    model = MADDPG(
        "MlpPolicy", venv, seed=0, learning_starts=60, batch_size=16, buffer_size=2_000, policy_kwargs=policy_kwargs
    )  # fmt: skip
    model.learn(300)
    assert model._n_updates > 0
    obs = venv.reset()
    actions = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model.zip")
    ckpt.unlink()
    loaded = MADDPG.load(tmp_path / "model.zip")
    fx = loaded.actor.features_extractor
    assert fx.n_evaders == 2 and fx.features_dim == 117
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    venv.close()


def test_the_yaml_bounded_block_trains_on_two_evaders_and_refuses_another_filter(
    tmp_path, capsys, checkpoint
):
    from sb3_pmc.train import ConfigError
    from sb3_pmc.train import main as train_main

    def train(filter_path: str, logs: str):
        return train_main(
            ["--algo", "maddpg", "--env", "FugitiveEscape-v0", "--variant", "PMC-Heu-Bounded",
             "-params", "env_kwargs.n_evaders:2", f"env_kwargs.max_timesteps:{MAX_T}", "learning_starts:60",
             "actor_learning_starts:120", "n_envs:2", "batch_size:16",
             f"policy_kwargs.features_extractor.filter_checkpoint:{filter_path}",
             "-n", "300", "-f", str(tmp_path / logs), "--seed", "0", "--eval-freq", "-1", "--verbose", "0",
             "--no-progress"]
        )  # fmt: skip

    run_dir = train(checkpoint, "logs")
    model = MADDPG.load(run_dir / "FugitiveEscape-v0-PMC-Heu-Bounded.zip")
    assert model.env_kwargs["n_evaders"] == 2 and model.actor.features_extractor.n_evaders == 2
    other = tmp_path / "other.pt"
    PMCFilter(_one_evader_layout(max_timesteps=99), hidden=8).save(other)
    with pytest.raises(
        ConfigError,
        match=r"filter_checkpoint.*reads each evader's one-evader view.*max_timesteps: filter 99, view 30",
    ):
        train(str(other), "refused")
