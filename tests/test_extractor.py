"""The features extractor of the observation variants, its frozen filter, and single-agent SB3.

Covers: the features of each variant (whole tensors against the layout's fields), the
frozen filter (unchanged by Adam, weight decay and SB3's Polyak updates, eval mode whatever
``.train()`` says), checkpoint handling (absent file, other layout), the one-searcher
gymnasium env, and TD3 / SAC learning with the extractor, saved, and loaded in a fresh
process after the filter's ``.pt`` file is deleted.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.utils import polyak_update

import fugitive_escape
from fugitive_escape import FugitiveConfig, ObservationLayout
from sb3_pmc.common import single_agent
from sb3_pmc.common.extractors import (
    DETECTION_VARIANT_FIELDS,
    EXTRACTORS,
    GAUSSIAN_FEATURES,
    BaseObsFeaturesExtractor,
    FilterFeaturesExtractor,
    filter_features_kwargs,
    observation_variant_kwargs,
)
from sb3_pmc.common.single_agent import SingleSearcherEnv
from sb3_pmc.filters import FilterCheckpointError, PMCFilter, load_filter
from sb3_pmc.teams import make_team

MAX_T = 40  # short episodes: the layout (and so the filter) is for this env


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    # Tiny tensors on a shared 2-core machine: intra-op threads cost milliseconds per op
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def single_env():
    env = SingleSearcherEnv(max_timesteps=MAX_T)
    yield env
    env.close()


@pytest.fixture(scope="module")
def layout(single_env) -> ObservationLayout:
    return single_env.layout


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, layout):
    """An untrained PMC filter for the test env's layout, saved as a checkpoint."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("filter") / "pmc.pt"
    PMCFilter(layout).save(path)
    return path


@pytest.fixture(scope="module")
def observations(single_env) -> torch.Tensor:
    """``(B, D)`` observations of one seeded episode (with and without a previous detection)."""
    rng = np.random.default_rng(0)
    obs, _ = single_env.reset(seed=5)
    rows = [obs]
    for _ in range(MAX_T - 1):
        obs, _, terminated, truncated, _ = single_env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        rows.append(obs)
        if terminated or truncated:
            break
    return torch.as_tensor(np.stack(rows))


def extractor(space, checkpoint, layout, variant="filter") -> FilterFeaturesExtractor:
    return FilterFeaturesExtractor(space, **observation_variant_kwargs(variant, layout, checkpoint))


# -- features ------------------------------------------------------------------------------
def test_feature_dims_and_names_per_variant(single_env, layout, checkpoint):
    space = single_env.observation_space
    appended = sum(layout.fields[n].size for n in DETECTION_VARIANT_FIELDS)
    expected = {
        "base": layout.base_size,
        "detections": layout.base_size + appended,
        "filter": layout.base_size + len(GAUSSIAN_FEATURES) * 8,
    }
    assert appended == 11 and expected == {"base": 22, "detections": 33, "filter": 62}  # defaults
    for variant, dim in expected.items():
        ext = extractor(space, checkpoint, layout, variant)
        assert ext.features_dim == dim
        assert len(ext.feature_names) == dim
    names = extractor(space, checkpoint, layout, "detections").feature_names
    assert names[layout.base_size :] == [
        *(f"last_detection.{p}" for p in ("t", "x", "y", "vx", "vy")),
        *(f"previous_detection.{p}" for p in ("t", "x", "y", "vx", "vy")),
        "time_since_detection",
    ]


def test_base_and_detection_variants_are_the_layout_fields(single_env, layout, checkpoint, observations):
    space = single_env.observation_space
    base = observations[:, layout.base_slice]
    assert torch.equal(extractor(space, checkpoint, layout, "base")(observations), base)
    expected = torch.cat(
        [
            base,
            observations[:, layout["last_detection"]],
            observations[:, layout["previous_detection"]],
            observations[:, layout["time_since_detection"]],
        ],
        dim=1,
    )
    assert torch.equal(extractor(space, checkpoint, layout, "detections")(observations), expected)


def test_filter_variant_sorts_gaussians_and_centres_them_on_the_searcher(
    single_env, layout, checkpoint, observations
):
    ext = extractor(single_env.observation_space, checkpoint, layout)
    calls = []
    ext.filter.register_forward_hook(lambda m, args, out: calls.append(args[0].shape))
    features = ext(observations)
    assert calls == [observations.shape]  # one filter call for the whole batch

    assert torch.equal(features[:, : layout.base_size], observations[:, layout.base_slice])
    block = features[:, layout.base_size :].reshape(len(observations), 8, 5)
    assert (block[:, 1:, 0] <= block[:, :-1, 0]).all()  # lambda descending

    # an independent, row-by-row reference from the checkpoint's own filter
    mixture = load_filter(checkpoint, expected_layout=layout).predict(observations)
    weights, means, sigmas = (t.numpy() for t in (mixture.weights, mixture.means, mixture.sigmas))
    own = observations[:, layout["own_position"]].numpy()
    reference = np.empty(block.shape, dtype=np.float32)
    for b in range(len(observations)):
        order = np.argsort(-weights[b], kind="stable")
        reference[b, :, 0] = weights[b, order]
        reference[b, :, 1:3] = means[b, order] - own[b]
        reference[b, :, 3:5] = sigmas[b, order]
    assert not all((np.argsort(-w, kind="stable") == np.arange(8)).all() for w in weights)  # sorting matters
    np.testing.assert_array_equal(block.numpy(), reference)

    # hand-checked: the heaviest Gaussian of the first row, relative to the searcher
    k = int(np.argmax(weights[0]))
    x, y = own[0]
    np.testing.assert_array_equal(
        block[0, 0].numpy(),
        np.array([weights[0, k], means[0, k, 0] - x, means[0, k, 1] - y, *sigmas[0, k]], dtype=np.float32),
    )


def test_lead_options_append_the_last_detection_and_scale_offsets_to_cells(
    single_env, layout, checkpoint, observations
):
    space = single_env.observation_space
    # the env always has a last detection (the start); add a row without one, as a record
    # that does not exist yet is written (t = MISSING_TIME, zeros elsewhere)
    none_yet = observations[:1].clone()
    none_yet[:, layout["last_detection"]] = torch.tensor([-1.0, 0.0, 0.0, 0.0, 0.0])
    observations = torch.cat([observations, none_yet])
    paper = extractor(space, checkpoint, layout)(observations)
    kwargs = observation_variant_kwargs(
        "filter", layout, checkpoint, append_last_detection=True, offset_unit=50
    )
    assert kwargs["append_last_detection"] is True and kwargs["offset_unit"] == 50.0
    ext = FilterFeaturesExtractor(space, **kwargs)
    assert ext.features_dim == paper.shape[1] + 6 and len(ext.feature_names) == ext.features_dim
    assert ext.feature_names[-6:] == [f"last_detection.{p}" for p in ("t", "x", "y", "vx", "vy")] + [
        "time_since_detection"
    ]
    features = ext(observations)
    n = len(observations)
    base, k5 = layout.base_size, 5 * 8
    torch.testing.assert_close(features[:, :base], paper[:, :base], rtol=0, atol=0)
    # Gaussians: same weights and order, offsets and sigmas as tanh(cells / 50)
    ours, ref = features[:, base : base + k5].reshape(n, 8, 5), paper[:, base:].reshape(n, 8, 5)
    np.testing.assert_array_equal(ours[:, :, 0].numpy(), ref[:, :, 0].numpy())
    np.testing.assert_allclose(
        ours[:, :, 1:].numpy(), np.tanh(ref[:, :, 1:].numpy() * layout.map_size / 50), rtol=1e-6, atol=1e-7
    )
    # the record: t, vx, vy as observed; x, y relative to the searcher in 50-cell units, 0 if none
    record = observations[:, layout["last_detection"]].numpy()
    own = observations[:, layout["own_position"]].numpy()
    expected = record.copy()
    rel = np.tanh((record[:, 1:3] - own) * layout.map_size / 50)
    expected[:, 1:3] = np.where(record[:, :1] == -1.0, 0.0, rel)
    got = features[:, base + k5 :].numpy()
    np.testing.assert_allclose(got[:, :5], expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(got[:, 5], observations[:, layout["time_since_detection"]].numpy()[:, 0])
    assert (record[:, 0] == -1.0).any() and (record[:, 0] >= 0).any()  # both cases are covered
    # without offset_unit the record is appended as observed (map units)
    plain = FilterFeaturesExtractor(
        space, **observation_variant_kwargs("filter", layout, checkpoint, append_last_detection=True)
    )(observations)
    np.testing.assert_array_equal(plain[:, : base + k5].numpy(), paper.numpy())
    np.testing.assert_array_equal(plain[:, base + k5 : base + k5 + 5].numpy(), record)


def _radial(v: np.ndarray, unit_cells: float, map_size: float) -> np.ndarray:
    """``v / |v| * tanh(|v|)`` of offsets ``v`` (map units) in units of ``unit_cells``."""
    x = v * map_size / unit_cells
    r = np.linalg.norm(x, axis=-1, keepdims=True)
    return x * np.where(r > 1e-6, np.tanh(r) / np.maximum(r, 1e-6), 1.0)


def test_radial_squash_keeps_the_offsets_direction_at_any_distance(
    single_env, layout, checkpoint, observations
):
    space = single_env.observation_space
    opts = {"append_last_detection": True, "offset_unit": 50}
    component = FilterFeaturesExtractor(
        space, **observation_variant_kwargs("filter", layout, checkpoint, **opts)
    )
    kwargs = observation_variant_kwargs("filter", layout, checkpoint, offset_squash="radial", **opts)
    assert kwargs["offset_squash"] == "radial"
    radial = FilterFeaturesExtractor(space, **kwargs)
    assert radial.features_dim == component.features_dim
    n, base, k5 = len(observations), layout.base_size, 5 * 8
    got, per = radial(observations), component(observations)
    torch.testing.assert_close(got[:, :base], per[:, :base], rtol=0, atol=0)
    ours, ref = got[:, base : base + k5].reshape(n, 8, 5), per[:, base : base + k5].reshape(n, 8, 5)
    np.testing.assert_array_equal(ours[:, :, 0].numpy(), ref[:, :, 0].numpy())  # weights
    np.testing.assert_array_equal(ours[:, :, 3:].numpy(), ref[:, :, 3:].numpy())  # sigmas per component
    # the means' offsets: direction kept, length tanh-squashed (a reference from the filter itself)
    mixture = radial._sorted_mixture(observations)
    own = observations[:, layout["own_position"]].numpy()
    offsets = mixture[1].numpy() - own[:, None]
    np.testing.assert_allclose(
        ours[:, :, 1:3].numpy(), _radial(offsets, 50, layout.map_size), rtol=1e-5, atol=1e-7
    )
    far = np.linalg.norm(offsets * layout.map_size / 50, axis=-1) > 3
    assert far.any()
    unit = offsets[far] / np.linalg.norm(offsets[far], axis=-1, keepdims=True)
    np.testing.assert_allclose(ours[:, :, 1:3].numpy()[far], unit, atol=1e-2)  # far: the unit direction
    # the record's position relative to the searcher: the same squash
    record = observations[:, layout["last_detection"]].numpy()
    np.testing.assert_allclose(
        got[:, base + k5 + 1 : base + k5 + 3].numpy(),
        _radial(record[:, 1:3] - own, 50, layout.map_size),
        rtol=1e-5,
        atol=1e-7,
    )
    # per component the same far offsets mostly read as diagonals (what the option fixes)
    assert np.abs(np.abs(ref[:, :, 1:3].numpy()[far]) - 1).max(axis=-1).mean() < 0.2
    with pytest.raises(ValueError, match="offset_squash 'radial' needs offset_unit"):
        observation_variant_kwargs("filter", layout, checkpoint, offset_squash="radial")
    with pytest.raises(ValueError, match="offset_squash must be one of component, radial or None"):
        observation_variant_kwargs("filter", layout, checkpoint, offset_unit=50, offset_squash="polar")
    assert "offset_squash" not in observation_variant_kwargs(
        "filter", layout, checkpoint, offset_unit=50, offset_squash="component"
    )


def test_lead_options_are_refused_outside_the_filter_variant_or_with_bad_values(
    single_env, layout, checkpoint
):
    space = single_env.observation_space
    with pytest.raises(ValueError, match="only apply to the 'filter' variant"):
        observation_variant_kwargs("detections", layout, append_last_detection=True)
    with pytest.raises(ValueError, match="only apply to the 'filter' variant"):
        FilterFeaturesExtractor(space, layout=layout.to_dict(), variant="base", offset_unit=50.0)
    for bad in (0, -3.0, True, "50"):
        with pytest.raises(ValueError, match="offset_unit must be a positive number"):
            observation_variant_kwargs("filter", layout, checkpoint, offset_unit=bad)
    # the paper's kwargs stay as they were: no option keys at all
    assert not {"append_last_detection", "offset_unit"} & set(
        observation_variant_kwargs("filter", layout, checkpoint)
    )


# -- frozen filter -------------------------------------------------------------------------
def test_filter_is_frozen_under_adam_weight_decay_and_train_mode(
    single_env, layout, checkpoint, observations
):
    torch.manual_seed(1)
    ext = extractor(single_env.observation_space, checkpoint, layout)
    before = {k: v.clone() for k, v in ext.state_dict().items()}
    assert before and all(k.startswith("filter.") for k in before)  # the zip carries them
    head = torch.nn.Linear(ext.features_dim, 3)
    head_before = head.weight.detach().clone()
    opt = torch.optim.Adam([*ext.parameters(), *head.parameters()], lr=1e-2, weight_decay=0.1)
    ext.train()
    for _ in range(5):
        opt.zero_grad()
        loss = head(ext(observations)).pow(2).mean()
        loss.backward()
        opt.step()
    assert not torch.equal(head.weight, head_before)  # the head did learn
    after = ext.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert ext.training and not any(m.training for m in ext.filter.modules())
    assert list(ext.filter.parameters()) == []  # weights are buffers: in no optimiser
    assert all(not t.requires_grad and t.grad is None for t in ext.filter.buffers())


def test_why_buffers_sb3_polyak_moves_frozen_parameters_but_not_the_filter(single_env, layout, checkpoint):
    # Adam skips a requires_grad=False parameter (grad None), weight decay included...
    torch.manual_seed(2)
    frozen = torch.nn.Parameter(torch.randn(64), requires_grad=False)
    value = frozen.detach().clone()
    trained = torch.nn.Parameter(torch.randn(3))
    opt = torch.optim.Adam([frozen, trained], lr=0.1, weight_decay=0.5)
    trained.sum().backward()
    opt.step()
    assert torch.equal(frozen, value)
    # ...but SB3's target update rewrites every parameter: frozen copies drift by rounding
    target = torch.nn.Parameter(value.clone(), requires_grad=False)
    for _ in range(50):
        polyak_update([frozen], [target], 0.005)
    assert not torch.equal(target, value)
    # the extractor's filter is in neither .parameters() list
    a = extractor(single_env.observation_space, checkpoint, layout)
    b = extractor(single_env.observation_space, checkpoint, layout)
    polyak_update(a.parameters(), b.parameters(), 0.005)
    assert all(
        torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True)
    )


def test_each_variant_has_its_own_class_and_the_variant_key_still_builds_it(single_env, layout, checkpoint):
    space = single_env.observation_space
    obs = torch.as_tensor(np.stack([single_env.reset(seed=s)[0] for s in range(4)]))
    for variant, cls in EXTRACTORS.items():
        kwargs = observation_variant_kwargs(variant, layout, checkpoint)
        own = cls(space, **kwargs)
        via_key = FilterFeaturesExtractor(space, **kwargs)  # how zips saved before the split load
        assert type(own) is type(via_key) is cls and own.variant == variant
        torch.testing.assert_close(own(obs), via_key(obs), rtol=0, atol=0)
        assert own.features_dim == len(own.feature_names)
    from sb3_pmc.zoo.config import DEFAULT_EXTRACTORS  # the YAML's class paths (no torch import there)

    assert {v: f"{c.__module__}.{c.__qualname__}" for v, c in EXTRACTORS.items()} == DEFAULT_EXTRACTORS
    with pytest.raises(ValueError, match="is the 'base' variant, not 'detections'"):
        BaseObsFeaturesExtractor(space, layout=layout.to_dict(), variant="detections")
    with pytest.raises(ValueError, match="only apply to the 'filter' variant"):
        FilterFeaturesExtractor(
            space, layout=layout.to_dict(), variant="detections", append_last_detection=True
        )


# -- arguments and checkpoints -------------------------------------------------------------
def test_bad_variant_and_missing_layout_are_refused(single_env, layout, checkpoint):
    space = single_env.observation_space
    with pytest.raises(ValueError, match="'partial'"):
        FilterFeaturesExtractor(space, layout=layout.to_dict(), variant="partial")
    with pytest.raises(ValueError, match="'partial'"):
        filter_features_kwargs(checkpoint, variant="partial")
    with pytest.raises(ValueError, match="observation layout"):
        FilterFeaturesExtractor(space, variant="base")
    with pytest.raises(ValueError, match="filter_checkpoint or filter_spec"):
        FilterFeaturesExtractor(space, layout=layout.to_dict(), variant="filter")
    with pytest.raises(ValueError, match="needs a filter checkpoint"):
        observation_variant_kwargs("filter", layout)


def test_checkpoint_of_another_layout_is_refused(tmp_path, single_env, layout):
    space = single_env.observation_space
    paths = []
    for config in (FugitiveConfig(n_search_parties=4), FugitiveConfig()):  # other size; same size
        other = ObservationLayout.for_config(config)
        paths.append(path := tmp_path / f"other_{len(paths)}.pt")
        PMCFilter(other).save(path)
        with pytest.raises(FilterCheckpointError, match="does not match"):
            FilterFeaturesExtractor(space, layout=layout.to_dict(), filter_checkpoint=path)
        with pytest.raises(FilterCheckpointError, match="does not match"):
            filter_features_kwargs(path, layout=layout)
        spec = filter_features_kwargs(path)["filter_spec"]
        with pytest.raises(FilterCheckpointError, match="does not match"):
            FilterFeaturesExtractor(space, layout=layout.to_dict(), filter_spec=spec)
    # the checkpoint's own layout, without the env's: the observation size still tells
    with pytest.raises(ValueError, match="observation space has shape"):
        FilterFeaturesExtractor(space, **filter_features_kwargs(paths[0]))


def test_absent_checkpoint_needs_the_spec_and_then_the_state_dict(tmp_path, single_env, layout, observations):
    space = single_env.observation_space
    path = tmp_path / "gone.pt"
    torch.manual_seed(3)
    PMCFilter(layout).save(path)
    kwargs = filter_features_kwargs(path, layout=layout)
    assert "state_dict" not in kwargs["filter_spec"]
    json.dumps(kwargs)  # plain types only: fit for SB3's saved policy_kwargs
    original = FilterFeaturesExtractor(space, **kwargs)
    path.unlink()

    without_spec = {k: v for k, v in kwargs.items() if k != "filter_spec"}
    with pytest.raises(FileNotFoundError, match=r"gone\.pt.*filter_features_kwargs"):
        FilterFeaturesExtractor(space, **without_spec)
    rebuilt = FilterFeaturesExtractor(space, **kwargs)  # no error: the weights come later
    with pytest.raises(RuntimeError, match="no trained weights"):
        rebuilt(observations)
    rebuilt.load_state_dict(original.state_dict())
    assert torch.equal(rebuilt(observations), original(observations))


# -- the single-searcher env ---------------------------------------------------------------
def test_single_searcher_env_passes_the_checkers_and_is_registered():
    gym_check_env(SingleSearcherEnv(max_timesteps=MAX_T), skip_render_check=True)
    sb3_check_env(SingleSearcherEnv(agent="helicopter_0", max_timesteps=MAX_T))
    importlib.reload(single_agent)  # registration is guarded against a second import
    env = gymnasium.make(single_agent.ENV_ID, max_timesteps=MAX_T)
    assert isinstance(env.unwrapped, single_agent.SingleSearcherEnv)  # the reloaded class
    with pytest.raises(ValueError, match="unknown agent"):
        SingleSearcherEnv(agent="party_9", max_timesteps=MAX_T)


def test_single_searcher_env_is_the_team_env_with_one_row_replaced(single_env):
    """Same seeds, same actions: the wrapper's transitions are the multi-agent env's."""
    par = fugitive_escape.parallel_env(max_timesteps=MAX_T)
    team = make_team("heuristic", par.config, seed=0)
    names, me = par.possible_agents, single_env.agent_index
    rng = np.random.default_rng(4)
    obs, info = single_env.reset(seed=11)
    p_obs, _ = par.reset(seed=11)
    team.seed_copies([11])
    start = True
    for _ in range(15):
        batch = np.stack([p_obs[a] for a in names])
        np.testing.assert_array_equal(obs, batch[me])
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        team_actions, _ = team.predict(batch, episode_start=np.array([start]))
        start = False
        joint = {a: team_actions[i] for i, a in enumerate(names)} | {names[me]: action}
        p_obs, p_rew, p_term, p_trunc, p_info = par.step(joint)
        obs, reward, terminated, truncated, info = single_env.step(action)
        assert reward == p_rew[names[me]] and (terminated, truncated) == (
            p_term[names[me]],
            p_trunc[names[me]],
        )
        assert info["t"] == p_info[names[me]]["t"]


# -- SB3 algorithms: learn, save, delete the filter file, load in a fresh process ----------
RUNS = {  # name: (algorithm, variant, learning steps)
    "td3_filter": (TD3, "filter", 200),
    "sac_filter": (SAC, "filter", 200),
    "td3_base": (TD3, "base", 80),
    "sac_detections": (SAC, "detections", 80),
}

LOAD_IN_FRESH_PROCESS = textwrap.dedent(
    """
    import json, sys
    import numpy as np, torch
    from stable_baselines3 import SAC, TD3
    torch.set_num_threads(1)
    obs = np.load(sys.argv[1])
    out = {}
    for name, algo, path in json.loads(sys.argv[2]):
        model = {"TD3": TD3, "SAC": SAC}[algo].load(path, device="cpu")
        out[name] = model.predict(obs, deterministic=True)[0].tolist()
    print(json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, single_env, observations):
    """Each run learned, saved, its in-process actions; the filter file deleted afterwards."""
    root = tmp_path_factory.mktemp("sb3")
    torch.manual_seed(7)
    filter_path = root / "pmc.pt"
    PMCFilter(single_env.layout).save(filter_path)
    runs = {}
    for name, (algo, variant, steps) in RUNS.items():
        policy_kwargs = dict(
            features_extractor_class=FilterFeaturesExtractor,
            features_extractor_kwargs=filter_features_kwargs(filter_path, variant, layout=single_env.layout),
            net_arch=[16],
        )
        model = algo(
            "MlpPolicy", single_env, policy_kwargs=policy_kwargs, learning_starts=50, batch_size=32, seed=0
        )
        model.learn(steps)
        path = root / f"{name}.zip"
        model.save(path)
        actions = model.predict(observations.numpy(), deterministic=True)[0]
        runs[name] = {"model": model, "path": path, "actions": actions}
    original = {k: v.clone() for k, v in load_filter(filter_path).state_dict().items()}
    filter_path.unlink()
    return {"root": root, "runs": runs, "filter_state": original}


def filter_copies(model) -> list[FilterFeaturesExtractor]:
    return [m for m in model.policy.modules() if isinstance(m, FilterFeaturesExtractor)]


def test_td3_and_sac_keep_every_filter_copy_bit_identical(trained):
    for name in ("td3_filter", "sac_filter"):
        model = trained["runs"][name]["model"]
        copies = filter_copies(model)
        assert len(copies) == {"td3_filter": 4, "sac_filter": 3}[name]  # no shared extractor
        model.policy.set_training_mode(True)  # what SB3's train() calls (targets stay in eval)
        trained_copies = [model.policy.actor.features_extractor, model.policy.critic.features_extractor]
        assert all(ext.training for ext in trained_copies)
        for ext in copies:
            assert not any(m.training for m in ext.filter.modules())
            state = ext.filter.state_dict()
            assert all(torch.equal(state[k], v) for k, v in trained["filter_state"].items())


def test_saved_models_load_in_a_fresh_process_without_the_filter_file(trained, observations):
    root, runs = trained["root"], trained["runs"]
    np.save(root / "obs.npy", observations.numpy())
    spec = [(name, RUNS[name][0].__name__, str(run["path"])) for name, run in runs.items()]
    result = subprocess.run(
        [sys.executable, "-c", LOAD_IN_FRESH_PROCESS, str(root / "obs.npy"), json.dumps(spec)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=root,
    )
    assert result.returncode == 0, result.stderr
    loaded = json.loads(result.stdout.strip().splitlines()[-1])
    for name, run in runs.items():
        np.testing.assert_array_equal(np.asarray(loaded[name], dtype=np.float32), run["actions"])


def test_loaded_model_has_the_original_filter_weights(trained, observations):
    run = trained["runs"]["td3_filter"]
    model = TD3.load(run["path"], device="cpu")  # the .pt file is gone
    copies = filter_copies(model)
    assert len(copies) == 4
    for ext in copies:
        state = ext.filter.state_dict()
        assert all(torch.equal(state[k], v) for k, v in trained["filter_state"].items())
    np.testing.assert_array_equal(model.predict(observations.numpy(), deterministic=True)[0], run["actions"])


def test_a_saved_model_loads_while_its_checkpoint_path_holds_an_unfinished_fit(trained, observations):
    """A refit killed midway at the old path must not stop the model (whose zip has the
    weights) from loading; before, the extractor re-read that file and raised."""
    run = trained["runs"]["td3_filter"]
    path = run["model"].policy.actor.features_extractor.filter_checkpoint
    torch.manual_seed(99)  # other weights than the zip's
    PMCFilter(run["model"].policy.actor.features_extractor.layout).save(
        path, training={"fit_complete": False, "epochs_run": 3}
    )
    try:
        with pytest.raises(FilterCheckpointError, match="did not finish"):
            load_filter(path)
        model = TD3.load(run["path"], device="cpu")
    finally:
        os.unlink(path)
    for ext in filter_copies(model):
        state = ext.filter.state_dict()
        assert all(torch.equal(state[k], v) for k, v in trained["filter_state"].items())
    np.testing.assert_array_equal(model.predict(observations.numpy(), deterministic=True)[0], run["actions"])


def test_the_prior_action_is_the_highest_prob_rule_toward_the_top_gaussian(
    single_env, layout, checkpoint, observations
):
    from sb3_pmc.teams.steering import steer

    space = single_env.observation_space
    n_agents = layout.fields["identity"].size
    speeds = [20.0] * (n_agents - 1) + [127.0]
    kwargs = observation_variant_kwargs(
        "filter", layout, checkpoint, offset_unit=50, prior_action="top_gaussian", agent_speeds=speeds
    )
    ext = FilterFeaturesExtractor(space, **kwargs)
    plain = FilterFeaturesExtractor(
        space, **observation_variant_kwargs("filter", layout, checkpoint, offset_unit=50)
    )
    assert ext.features_dim == plain.features_dim + 2 and ext.feature_names[-2:] == [
        "prior_action[0]",
        "prior_action[1]",
    ]
    # every agent's row: the same observations with each identity in turn
    rows = []
    for i in range(n_agents):
        o = observations.clone()
        o[:, layout["identity"]] = torch.eye(n_agents)[i]
        rows.append(o)
    obs = torch.cat(rows)
    features = ext(obs)
    torch.testing.assert_close(features[:, :-2], plain(obs), rtol=0, atol=0)
    mixture = load_filter(checkpoint).predict(obs)
    top = mixture.means[torch.arange(len(obs)), mixture.weights.argmax(dim=1)].numpy() * layout.map_size
    own = obs[:, layout["own_position"]].numpy() * layout.map_size
    speed = np.repeat(speeds, len(observations))
    np.testing.assert_allclose(
        ext.prior_actions(features).numpy(), steer(own, top, speed), rtol=1e-5, atol=1e-6
    )


def test_a_prior_action_needs_the_agents_speeds_and_the_filter_variant(single_env, layout, checkpoint):
    n_agents = layout.fields["identity"].size
    with pytest.raises(ValueError, match="prior_action needs agent_speeds"):
        observation_variant_kwargs("filter", layout, checkpoint, prior_action="top_gaussian")
    with pytest.raises(ValueError, match="prior_action must be one of top_gaussian"):
        observation_variant_kwargs("filter", layout, checkpoint, prior_action="nearest", agent_speeds=[1.0])
    with pytest.raises(ValueError, match="only apply to the 'filter' variant"):
        observation_variant_kwargs("base", layout, prior_action="top_gaussian", agent_speeds=[1.0] * n_agents)
    with pytest.raises(ValueError, match="agent_speeds has 2 values"):
        FilterFeaturesExtractor(
            single_env.observation_space,
            **observation_variant_kwargs(
                "filter", layout, checkpoint, prior_action="top_gaussian", agent_speeds=[1.0, 2.0]
            ),
        )
