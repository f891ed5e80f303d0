"""Exploration noise the authors' way: the discrete OU process, one noise per VecEnv row with
per-agent multipliers, its decay, its YAML keys, and a model trained with it saved, loaded
(safely too), rerun and resumed."""

from __future__ import annotations

import pickle
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import (
    NormalActionNoise,
    OrnsteinUhlenbeckActionNoise,
    VectorizedActionNoise,
)

import fugitive_escape
from sb3_pmc.common.safe_load import load_maddpg, read_data, safe_custom_objects
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.maddpg import MADDPG
from sb3_pmc.maddpg.noise import DiscreteOUActionNoise, PerAgentActionNoise, speed_multipliers
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.callbacks import NoiseDecayCallback
from sb3_pmc.zoo.config import LinearSchedule, resolve, validate_hyperparams
from sb3_pmc.zoo.experiment import agent_max_speeds

ENV_KWARGS = {"max_timesteps": 30}
N_AGENTS = 6
#: the authors' noise, on the tiny block of tests/test_zoo.py
OU_BLOCK = {
    "n_timesteps": 240,
    "n_envs": 2,
    "env_kwargs": ENV_KWARGS,
    "buffer_size": 100,  # 600 rows = 50 VecEnv steps: the buffer wraps during the run
    "learning_starts": 30,
    "batch_size": 32,
    "train_freq": 8,
    "gradient_steps": 1,
    "noise_type": "ou-discrete",
    "noise_std": "lin_0.1",
    "noise_decay_fraction": 0.75,
    "noise_per_agent": "speed",
    "normalize_rewards": True,
    "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "detections"}},
}
NAME = "FugitiveEscape-v0-Detections"
SPEED_MULT = np.array([1.0] * 5 + [20 / 127])


def authors_ou(n_agents: int = N_AGENTS, n_copies: int = 2, scale: float = 0.1) -> PerAgentActionNoise:
    base = DiscreteOUActionNoise(np.zeros(2), np.full(2, 15.0), theta=0.15, scale=scale)
    return PerAgentActionNoise(base, n_copies * n_agents, [1.0] * n_agents)


# -- the process ------------------------------------------------------------------------------
def test_discrete_ou_is_the_authors_recursion():
    noise = DiscreteOUActionNoise(np.zeros(2), np.full(2, 15.0), theta=0.15, scale=0.1)
    np.random.seed(3)
    out = np.stack([noise() for _ in range(6)])
    np.random.seed(3)
    eps = np.random.normal(size=(6, 2))
    x, expected = np.zeros(2), []
    for e in eps:  # their OUNoise: dx = theta (mu - x) + sigma randn; x += dx; x * scale
        x = x + 0.15 * (0.0 - x) + 15.0 * e
        expected.append(0.1 * x)
    np.testing.assert_allclose(out, np.array(expected, dtype=np.float32), rtol=1e-6)
    assert out.dtype == np.float32
    noise.reset()
    np.testing.assert_array_equal(noise.state, [0.0, 0.0])


def test_discrete_ou_std_and_autocorrelation_match_the_formulas():
    noise = DiscreteOUActionNoise(np.zeros(2), np.full(2, 15.0), theta=0.15, scale=0.1)
    # the authors' values: scale * sigma / sqrt(1 - (1 - theta)^2) = 2.847
    np.testing.assert_allclose(noise.stationary_std, [2.8475, 2.8475], atol=1e-4)
    np.random.seed(0)
    x = np.stack([noise() for _ in range(100_200)])[200:].astype(np.float64)  # 200 steps to settle
    np.testing.assert_allclose(x.std(axis=0), noise.stationary_std, rtol=0.03)
    np.testing.assert_allclose(x.mean(axis=0), [0.0, 0.0], atol=0.15)
    x -= x.mean(axis=0)
    lags = np.arange(1, 11)
    acf = np.array([(x[k:] * x[:-k]).mean(axis=0) / x.var(axis=0) for k in lags])
    np.testing.assert_allclose(acf, np.repeat((0.85**lags)[:, None], 2, axis=1), atol=0.02)
    # a clipped action is mostly saturated early on: |noise| > 1 about 73 % of the time
    assert 0.65 < (np.abs(x) > 1).mean() < 0.8


def test_discrete_ou_with_another_dt_and_bad_theta():
    noise = DiscreteOUActionNoise(np.zeros(1), np.ones(1), theta=0.5, dt=0.5, scale=2.0)
    a = 1 - 0.25
    np.testing.assert_allclose(noise.stationary_std, [2.0 * np.sqrt(0.5) / np.sqrt(1 - a * a)])
    with pytest.raises(ValueError, match=r"theta \* dt must be in \(0, 2\)"):
        DiscreteOUActionNoise(np.zeros(1), np.ones(1), theta=0.0)


# -- one noise per row ------------------------------------------------------------------------
def test_per_agent_noise_rows_multipliers_and_scale():
    noise = PerAgentActionNoise(
        DiscreteOUActionNoise(np.zeros(2), np.full(2, 15.0), scale=0.1), 12, SPEED_MULT
    )
    assert noise.n_envs == 12 and len(noise.noises) == 12
    np.testing.assert_allclose(noise.row_multipliers(), np.tile(SPEED_MULT, 2))
    np.testing.assert_allclose([n.scale for n in noise.noises], 0.1 * np.tile(SPEED_MULT, 2))
    noise.set_scale(0.04)
    np.testing.assert_allclose([n.scale for n in noise.noises], 0.04 * np.tile(SPEED_MULT, 2))
    np.testing.assert_array_equal([n._sigma for n in noise.noises], np.full((12, 2), 15.0))  # not sigma
    # the rows are independent: different draws, each its own state
    out = noise()
    assert out.shape == (12, 2) and len({tuple(r) for r in out}) == 12
    np.testing.assert_allclose(
        out, np.stack([n.scale * n.state for n in noise.noises]).astype(np.float32), rtol=1e-6
    )

    normal = PerAgentActionNoise(NormalActionNoise(np.zeros(2), np.full(2, 0.3)), 12, SPEED_MULT)
    np.testing.assert_allclose(
        np.stack([n._sigma for n in normal.noises]), 0.3 * np.tile(SPEED_MULT, 2)[:, None] * np.ones((12, 2))
    )
    normal.set_scale(0.0)
    np.testing.assert_array_equal(normal(), np.zeros((12, 2), np.float32))

    with pytest.raises(ValueError, match="whole number of copies of 6 agents"):
        PerAgentActionNoise(NormalActionNoise(np.zeros(2), np.ones(2)), 10, SPEED_MULT)
    with pytest.raises(ValueError, match="not OrnsteinUhlenbeckActionNoise"):
        PerAgentActionNoise(OrnsteinUhlenbeckActionNoise(np.zeros(2), np.ones(2)), 6)
    with pytest.raises(ValueError, match="no single scale"):
        PerAgentActionNoise(NormalActionNoise(np.zeros(2), np.array([0.1, 0.2])), 6)


def test_reset_zeroes_only_the_given_rows():
    noise = authors_ou()
    np.random.seed(0)
    for _ in range(5):
        noise()
    before = np.stack([n.state for n in noise.noises])
    assert np.all(before != 0)
    noise.reset(indices=[1, 7])  # what SB3's collect_rollouts does for finished rows
    after = np.stack([n.state for n in noise.noises])
    expected = before.copy()
    expected[[1, 7]] = 0.0
    np.testing.assert_array_equal(after, expected)
    noise.reset()
    np.testing.assert_array_equal(np.stack([n.state for n in noise.noises]), np.zeros((12, 2)))


def test_speed_multipliers_of_the_default_env_follow_possible_agents():
    env = fugitive_escape.make("FugitiveEscape-v0")
    assert env.possible_agents == [f"party_{i}" for i in range(5)] + ["helicopter_0"]
    venv = make_parallel_vec_env(1, seed=0)
    speeds = agent_max_speeds({}, venv.possible_agents)
    venv.close()
    assert speeds == [20.0] * 5 + [127.0]
    np.testing.assert_allclose(speed_multipliers(speeds), [20 / 20] * 5 + [20 / 127])
    assert agent_max_speeds({"helicopter_speed": 40.0, "n_search_parties": 2}) == [20.0, 20.0, 40.0]
    with pytest.raises(ValueError, match="not the env's"):
        agent_max_speeds({}, ["helicopter_0"])
    with pytest.raises(ValueError, match="finite numbers > 0"):
        speed_multipliers([20.0, 0.0])


# -- the decay --------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["ou-discrete", "normal"])
def test_the_decay_callback_takes_the_scale_linearly_to_0_over_the_fraction(kind):
    if kind == "ou-discrete":
        noise = PerAgentActionNoise(
            DiscreteOUActionNoise(np.zeros(2), np.full(2, 15.0), scale=0.1), 12, SPEED_MULT
        )
        amplitudes = lambda: np.array([n.scale for n in noise.noises])  # noqa: E731
    else:
        noise = PerAgentActionNoise(NormalActionNoise(np.zeros(2), np.full(2, 0.1)), 12, SPEED_MULT)
        amplitudes = lambda: np.array([n._sigma[0] for n in noise.noises])  # noqa: E731
    callback = NoiseDecayCallback(LinearSchedule(0.1), decay_fraction=0.75)
    callback.model = SimpleNamespace(action_noise=noise, _current_progress_remaining=1.0)
    progress = np.array([0.0, 0.15, 0.375, 0.6, 0.75, 0.9, 1.0])
    scales = []
    for p in progress:
        callback.model._current_progress_remaining = 1.0 - p
        callback.on_rollout_start()
        scales.append(callback.scale)
        np.testing.assert_allclose(amplitudes(), callback.scale * np.tile(SPEED_MULT, 2), atol=1e-15)
    np.testing.assert_allclose(scales, [0.1, 0.08, 0.05, 0.02, 0.0, 0.0, 0.0], atol=1e-12)
    if kind == "ou-discrete":  # the output scale decays, not the process's sigma
        np.testing.assert_array_equal([n._sigma for n in noise.noises], np.full((12, 2), 15.0))


def test_the_decay_callback_still_decays_sb3s_own_vectorized_noise():
    noise = VectorizedActionNoise(NormalActionNoise(np.zeros(2), np.full(2, 0.3)), 4)
    callback = NoiseDecayCallback(LinearSchedule(0.3), decay_fraction=1.0)
    callback.model = SimpleNamespace(action_noise=noise, _current_progress_remaining=0.5)
    callback.on_rollout_start()
    np.testing.assert_allclose(np.stack([n._sigma for n in noise.noises]), np.full((4, 2), 0.15))


# -- the YAML keys ----------------------------------------------------------------------------
def check(updates: dict) -> dict:
    block = {k: v for k, v in {**OU_BLOCK, **updates}.items() if v is not ...}
    return validate_hyperparams(block, "test.yml [X]")


@pytest.mark.parametrize(
    ("update", "pattern"),
    [
        (
            {"noise_type": "normal", "noise_theta": 0.2},
            r"'noise_theta': only applies to noise_type: ou-discrete, not 'normal'",
        ),
        (
            {"noise_type": "ornstein-uhlenbeck", "noise_per_agent": ..., "noise_sigma": 1.0},
            r"'noise_sigma': only applies to noise_type: ou-discrete",
        ),
        ({"noise_theta": 0.0}, r"'noise_theta': must be in \(0.0, 1.0\], got 0.0"),
        ({"noise_theta": 1.5}, r"'noise_theta': must be in \(0.0, 1.0\]"),
        ({"noise_theta": "fast"}, r"'noise_theta': expected a number"),
        ({"noise_sigma": 0}, r"'noise_sigma': must be in \(0.0, inf\]"),
        ({"noise_per_agent": "fast"}, r"'noise_per_agent': expected one of 'equal', 'speed', got 'fast'"),
        (
            {"noise_type": ..., "noise_std": ..., "noise_decay_fraction": ...},
            r"'noise_per_agent': needs a noise_type",
        ),
        (
            {"noise_type": "ornstein-uhlenbeck"},
            r"'noise_per_agent': speed works with noise_type normal or ou-discrete",
        ),
        (
            {"noise_type": "ou-discret"},
            r"'noise_type': unknown noise type 'ou-discret' \(did you mean 'ou-discrete'\?\)",
        ),
        ({"normalize_rewards": "yes"}, r"'normalize_rewards': expected true or false, got str 'yes'"),
        ({"noise_std": "lin_x"}, r"'noise_std': expected a number or lin_"),
    ],
)
def test_bad_noise_keys_name_the_key(update, pattern):
    with pytest.raises(ValueError, match=r"^test\.yml \[X\]: " + pattern):
        check(update)


def test_the_noise_keys_resolve_into_the_authors_noise_and_the_reward_switch():
    venv = make_parallel_vec_env(1, ENV_KWARGS, seed=0)
    hp = check({"noise_theta": 0.2, "noise_sigma": 10.0})
    resolved = resolve(hp, venv.n_agents, venv.layout, 2, agent_speeds=agent_max_speeds(ENV_KWARGS))
    noise = resolved.model_kwargs["action_noise"]
    assert isinstance(noise, PerAgentActionNoise) and noise.n_envs == 2 * N_AGENTS
    base = noise.base_noise
    assert isinstance(base, DiscreteOUActionNoise)
    assert (base._theta, base._dt, base.scale) == (0.2, 1.0, 0.1)
    np.testing.assert_array_equal(base._sigma, [10.0, 10.0])
    np.testing.assert_allclose(noise.multipliers, SPEED_MULT)
    assert resolved.noise_schedule == LinearSchedule(0.1) and resolved.noise_decay_fraction == 0.75
    assert resolved.model_kwargs["replay_buffer_kwargs"] == {"normalize_rewards": True}
    text = resolved.describe()["action_noise"]
    assert text.startswith("DiscreteOUActionNoise(theta=0.2, sigma=10.0, dt=1, scale=0.1)")
    assert "x = 0 at each episode start" in text and "output scale -> 0 linearly over 0.75" in text
    assert "[1.0, 1.0, 1.0, 1.0, 1.0, 0.1575] (speed)" in text
    assert yaml.safe_load(yaml.safe_dump(resolved.describe())) == resolved.describe()  # plain YAML

    # the defaults: the authors' theta 0.15 and sigma 15, equal agents; no reward switch
    hp = check({"noise_per_agent": ..., "normalize_rewards": ...})
    resolved = resolve(hp, venv.n_agents, venv.layout, 2)
    noise = resolved.model_kwargs["action_noise"]
    assert (noise.base_noise._theta, float(noise.base_noise._sigma[0])) == (0.15, 15.0)
    assert noise.multipliers == [1.0] * N_AGENTS
    assert "replay_buffer_kwargs" not in resolved.model_kwargs
    # normal with equal agents stays SB3's one-row noise (SB3 copies it per row, as before)
    hp = check(
        {"noise_type": "normal", "noise_std": 0.2, "noise_per_agent": "equal", "noise_decay_fraction": ...}
    )
    noise = resolve(hp, venv.n_agents, venv.layout, 2).model_kwargs["action_noise"]
    assert type(noise) is NormalActionNoise
    # speed needs the speeds, which only the env knows
    with pytest.raises(ValueError, match=r"'noise_per_agent': speed needs the 6 agents' max speeds"):
        resolve(check({}), venv.n_agents, venv.layout, 2)
    venv.close()


# -- a model trained with it ------------------------------------------------------------------
def tiny_model(seed: int = 0) -> tuple[MADDPG, object]:
    venv = make_parallel_vec_env(n_copies=2, env_kwargs=ENV_KWARGS, seed=seed)
    noise = PerAgentActionNoise(
        DiscreteOUActionNoise(np.zeros(2), np.full(2, 15.0), scale=0.1), venv.num_envs, SPEED_MULT
    )
    model = MADDPG(
        "MlpPolicy", venv, seed=seed, action_noise=noise, learning_starts=60, batch_size=16,
        buffer_size=6_000, train_freq=4, policy_kwargs={"net_arch": [8]},
        replay_buffer_kwargs={"normalize_rewards": True},
    )  # fmt: skip
    return model, venv


def test_a_model_with_the_noise_learns_saves_loads_and_reruns_identically(tmp_path, monkeypatch):
    model, venv = tiny_model()
    model.learn(N_AGENTS * 300, callback=NoiseDecayCallback(LinearSchedule(0.1), 0.75))
    assert model.action_noise is not None and isinstance(model.action_noise, PerAgentActionNoise)
    assert model.action_noise.scale == 0.0  # past 75 % of training
    assert model._n_updates > 0
    model.save(tmp_path / "m.zip")
    obs = venv.reset()
    actions, _ = model.predict(obs, deterministic=True)

    plain = MADDPG.load(tmp_path / "m.zip", env=venv)
    assert isinstance(plain.action_noise, PerAgentActionNoise)
    assert plain.action_noise.multipliers == model.action_noise.multipliers
    np.testing.assert_array_equal(plain.predict(obs, deterministic=True)[0], actions)

    import stable_baselines3.common.save_util as save_util

    def refuse(*_):
        raise AssertionError("a field was unpickled")

    monkeypatch.setattr(save_util.cloudpickle, "loads", refuse)
    safe = load_maddpg(tmp_path / "m.zip", env=venv, device="cpu")
    monkeypatch.undo()
    noise = safe.action_noise
    assert isinstance(noise, PerAgentActionNoise) and isinstance(noise.base_noise, DiscreteOUActionNoise)
    assert (noise.n_envs, noise.multipliers, noise.scale) == (12, model.action_noise.multipliers, 0.0)
    assert repr(noise.base_noise) == repr(model.action_noise.base_noise)
    np.testing.assert_array_equal(safe.predict(obs, deterministic=True)[0], actions)
    assert safe.replay_buffer.normalize_rewards  # replay_buffer_kwargs is plain JSON
    steps = safe.num_timesteps
    safe.learn(N_AGENTS * 40, reset_num_timesteps=False)  # trains on with the rebuilt noise
    assert safe.num_timesteps > steps

    # the same seed: the same noisy actions in the buffer, the same networks
    again, venv2 = tiny_model()
    again.learn(N_AGENTS * 300, callback=NoiseDecayCallback(LinearSchedule(0.1), 0.75))
    n = model.replay_buffer.size()
    assert again.replay_buffer.size() == n
    np.testing.assert_array_equal(again.replay_buffer.actions[:n], model.replay_buffer.actions[:n])
    np.testing.assert_array_equal(again.predict(obs, deterministic=True)[0], actions)
    # the noise did act: after the random warm-up, at a scale ~0.1, the search parties'
    # actions are mostly saturated at +-1; the helicopter's (x 20/127) much less often
    saturated = (np.abs(model.replay_buffer.actions[10:30]) == 1.0).mean(axis=(0, 2))
    assert saturated[np.arange(12) % 6 != 5].mean() > 0.5
    assert saturated[[5, 11]].mean() < 0.2
    venv.close()
    venv2.close()


def test_a_noise_for_another_number_of_rows_is_refused():
    model, venv = tiny_model()
    model.action_noise = authors_ou(n_copies=1)
    with pytest.raises(ValueError, match="action_noise has 6 rows, the env 12"):
        model.learn(N_AGENTS * 10)
    venv.close()


def test_the_safe_loader_refuses_a_per_agent_noise_it_cannot_rebuild(tmp_path):
    from sb3_pmc.common.safe_load import UnsafeModelError

    model, venv = tiny_model()
    model.save(tmp_path / "m.zip")
    data = read_data(tmp_path / "m.zip")
    assert isinstance(safe_custom_objects(data)["action_noise"], PerAgentActionNoise)
    data["action_noise"]["multipliers"] = "[1, 2]"
    with pytest.raises(UnsafeModelError, match=r"'action_noise' has multipliers = '\[1, 2\]', not a list"):
        safe_custom_objects(data)
    data["action_noise"]["multipliers"] = [1.0] * 6
    data["action_noise"]["_base_noise"] = "os.system('x')"
    with pytest.raises(UnsafeModelError, match="not a Normal, Ornstein-Uhlenbeck or DiscreteOU one"):
        safe_custom_objects(data)
    venv.close()


def test_the_noise_pickles():
    noise = authors_ou()
    np.random.seed(0)
    noise()
    copy = pickle.loads(pickle.dumps(noise))
    np.testing.assert_array_equal(
        np.stack([n.state for n in copy.noises]), np.stack([n.state for n in noise.noises])
    )


# -- python -m sb3_pmc.train with it, interrupted and resumed ---------------------------------
class InterruptAt(BaseCallback):
    """Raise KeyboardInterrupt once the run reaches ``env_steps`` (a Ctrl-C)."""

    def __init__(self, env_steps: int) -> None:
        super().__init__()
        self.env_steps = env_steps

    def _on_step(self) -> bool:
        if self.model.env_steps >= self.env_steps:
            raise KeyboardInterrupt
        return True


def test_a_zoo_run_with_the_authors_noise_resumes(tmp_path):
    conf = tmp_path / "ou.yml"
    conf.write_text(yaml.safe_dump({NAME: OU_BLOCK}))
    args = [
        "--env", NAME, "-conf", str(conf), "-f", str(tmp_path / "logs"), "--seed", "0",
        "--eval-freq", "-1", "--save-freq", "-1", "--save-replay-buffer", "--verbose", "0", "--no-progress",
    ]  # fmt: skip
    run = train_main(args, callbacks=[InterruptAt(90)])
    first = load_maddpg(run / f"{NAME}.zip", device="cpu")
    assert first.env_steps == 90
    noise = first.action_noise
    assert isinstance(noise, PerAgentActionNoise) and isinstance(noise.base_noise, DiscreteOUActionNoise)
    np.testing.assert_allclose(noise.multipliers, SPEED_MULT)
    # rollouts of 8 env steps: the last one started at 88 of 240 env steps
    assert noise.scale == pytest.approx(0.1 * (1 - 88 / 240 / 0.75))
    sb3 = yaml.safe_load((run / NAME / "sb3_kwargs.yml").read_text())
    assert sb3["action_noise"].startswith("DiscreteOUActionNoise(theta=0.15, sigma=15.0, dt=1, scale=0.1)")
    assert sb3["replay_buffer_kwargs"] == {"normalize_rewards": True}

    assert train_main(["--resume", *args]) == run
    final = MADDPG.load(run / f"{NAME}.zip", device="cpu")
    assert final.env_steps >= 240 and final.action_noise.scale == 0.0
    np.testing.assert_allclose(final.action_noise.multipliers, SPEED_MULT)
    with open(run / "replay_buffer.pkl", "rb") as f:
        buffer = pickle.load(f)
    assert buffer.full and buffer.normalize_rewards
    rewards = buffer.rewards.astype(np.float64).reshape(-1, 2, N_AGENTS)
    mean, std = buffer.reward_stats()
    np.testing.assert_allclose(mean, rewards.mean(axis=(0, 1)), atol=1e-12)
    np.testing.assert_allclose(
        std, np.where(rewards.std(axis=(0, 1)) > 0, rewards.std(axis=(0, 1)), 1.0), atol=1e-9
    )
