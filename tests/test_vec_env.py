"""The SB3 VecEnv of :mod:`sb3_pmc.common.vec_env`: row order, seeding, and the SuperSuit defects.

Each defect test first shows the defect on the plain SuperSuit stack
(``concat_vec_envs_v1(pettingzoo_env_to_vec_env_v1(env), n, base_class="stable_baselines3")``),
then that :func:`make_parallel_vec_env` does not have it.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import supersuit as ss
from pettingzoo.utils.wrappers import BaseParallelWrapper

import fugitive_escape
from sb3_pmc.common.vec_env import FugitiveVecEnv, make_parallel_vec_env

EPISODE = 20  # max_timesteps of the small test episodes
ENV_KWARGS = {"max_timesteps": EPISODE}
RECORDER_ID = "SB3PMCTestResetRecorder-v0"


class _ResetRecorder(BaseParallelWrapper):
    """Reports the seed and options its reset() received in the reset infos."""

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed)
        return obs, {a: {**info, "seed_arg": seed, "options_arg": options} for a, info in infos.items()}


def _recorder(**kwargs):
    return _ResetRecorder(fugitive_escape.parallel_env(**kwargs))


fugitive_escape.register(RECORDER_ID, _recorder)


@pytest.fixture
def closing():
    """Closes everything registered with it (vec envs, subprocesses) at teardown."""
    items = []
    yield lambda x: items.append(x) or x
    for x in items:
        x.close()


def plain_stack(n_copies: int, env=None, num_cpus: int = 0, **env_kwargs):
    """The plain SuperSuit stack this module fixes."""
    env = env if env is not None else fugitive_escape.parallel_env(**(env_kwargs or ENV_KWARGS))
    return ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), n_copies, num_cpus=num_cpus, base_class="stable_baselines3"
    )


def raw_reset(seed: int | None, env=None, **env_kwargs):
    """A raw ParallelEnv reset: (env, observations stacked in possible_agents order, infos)."""
    env = env if env is not None else fugitive_escape.parallel_env(**(env_kwargs or ENV_KWARGS))
    obs, infos = env.reset(seed=seed)
    return env, np.stack([obs[a] for a in env.possible_agents]), infos


def copy_actions(env, actions: np.ndarray, copy: int) -> dict[str, np.ndarray]:
    """The raw env's action dict for copy ``copy``'s rows of a VecEnv action array."""
    n = len(env.possible_agents)
    return {a: actions[copy * n + k] for k, a in enumerate(env.possible_agents)}


def random_actions(n_steps: int, n_rows: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n_steps, n_rows, 2)).astype(np.float32)


def rollout(venv, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations (reset, then after every step), rewards and dones of ``venv``."""
    observations, rewards, dones = [venv.reset()], [], []
    for a in actions:
        obs, rew, done, _ = venv.step(a)
        observations.append(obs)
        rewards.append(rew)
        dones.append(done)
    return np.stack(observations), np.stack(rewards), np.stack(dones)


# -- API and row order ----------------------------------------------------------------------
def test_api_and_row_order(closing):
    env, _, _ = raw_reset(None)
    n = len(env.possible_agents)
    venv = closing(make_parallel_vec_env(3, ENV_KWARGS, seed=7))
    assert isinstance(venv, FugitiveVecEnv)
    assert (venv.n_agents, venv.n_copies, venv.num_envs) == (n, 3, 3 * n)
    assert venv.possible_agents == env.possible_agents
    assert venv.layout == env.layout
    assert venv.observation_space == env.observation_space(env.possible_agents[0])
    assert venv.action_space == env.action_space(env.possible_agents[0])

    obs = venv.reset()
    # row i = agent i % n_agents of copy i // n_agents
    np.testing.assert_array_equal(
        obs[:, venv.layout["identity"]], np.tile(np.eye(n, dtype=np.float32), (3, 1))
    )
    for c in range(3):
        _, expected, infos = raw_reset(7 + c)
        np.testing.assert_array_equal(obs[c * n : (c + 1) * n], expected)
        for k, agent in enumerate(env.possible_agents):
            np.testing.assert_array_equal(
                venv.reset_infos[c * n + k]["evader_position"], infos[agent]["evader_position"]
            )


def test_render_mode_attr(closing):
    with pytest.raises(AttributeError):  # SuperSuit asks the gymnasium VectorEnv for get_attr
        plain_stack(1).get_attr("render_mode")
    venv = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=0))
    assert venv.get_attr("render_mode") == [None] * venv.num_envs
    assert venv.render_mode is None
    assert venv.get_attr("possible_agents", indices=0) == [venv.possible_agents]


# -- seeding ---------------------------------------------------------------------------------
def test_same_seed_same_episodes_and_copies_differ(closing):
    actions = random_actions(32, 12)  # 32 steps: one auto-reset at step 20
    obs_a, rew_a, done_a = rollout(closing(make_parallel_vec_env(2, ENV_KWARGS, seed=5)), actions)
    obs_b, rew_b, done_b = rollout(closing(make_parallel_vec_env(2, ENV_KWARGS, seed=5)), actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(done_a, done_b)
    expected_dones = np.zeros_like(done_a)
    expected_dones[EPISODE - 1] = True
    np.testing.assert_array_equal(done_a, expected_dones)
    # copy 0 and copy 1 play different episodes, before and after the auto-reset
    assert not np.array_equal(obs_a[:, :6], obs_a[:, 6:])
    assert not np.array_equal(obs_a[EPISODE:, :6], obs_a[EPISODE:, 6:])
    obs_c, _, _ = rollout(closing(make_parallel_vec_env(2, ENV_KWARGS, seed=6)), actions)
    assert not np.array_equal(obs_a, obs_c)


def test_seed_none_still_gives_distinct_copies(closing):
    venv = closing(make_parallel_vec_env(2, ENV_KWARGS))
    obs = venv.reset()
    assert not np.array_equal(obs[:6], obs[6:])
    assert not np.array_equal(obs, closing(make_parallel_vec_env(2, ENV_KWARGS)).reset())


def test_defect1_seed_works_with_sb3_semantics(closing):
    from stable_baselines3 import TD3

    plain = plain_stack(2)
    with pytest.raises(AttributeError):
        plain.seed(0)
    with pytest.raises(AttributeError):
        TD3("MlpPolicy", plain, seed=0, device="cpu")
    with pytest.raises(AttributeError):  # reset(seed=...) goes through the same seed()
        plain.reset(seed=0)

    venv = closing(make_parallel_vec_env(2, ENV_KWARGS))
    assert venv.seed(11) == [11] * 6 + [12] * 6  # per row: its copy's seed
    expected = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=11)).reset()
    np.testing.assert_array_equal(venv.reset(), expected)
    np.testing.assert_array_equal(venv.reset(seed=11), expected)
    # seeds are used once: a reset without seed() continues each copy's generator
    assert not np.array_equal(venv.reset(), expected)
    TD3("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs=dict(net_arch=[8]))


def test_defect1_seed_and_options_reach_each_copy(closing):
    plain = plain_stack(2, env=_recorder(**ENV_KWARGS))
    plain.reset(options={"x": 1})
    assert plain.reset_infos[0]["options_arg"] is None  # SuperSuit drops the options

    venv = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=4, env_id=RECORDER_ID))
    venv.set_options({"x": 1})
    venv.reset()
    assert [info["seed_arg"] for info in venv.reset_infos] == [4] * 6 + [5] * 6
    assert [info["options_arg"] for info in venv.reset_infos] == [{"x": 1}] * 12  # private key stripped
    venv.reset(options={"y": 2})
    assert [info["seed_arg"] for info in venv.reset_infos] == [None] * 12
    assert [info["options_arg"] for info in venv.reset_infos] == [{"y": 2}] * 12
    venv.reset()
    assert [info["options_arg"] for info in venv.reset_infos] == [None] * 12


# -- time limits -----------------------------------------------------------------------------
def test_defect2_timeouts_are_flagged(closing):
    actions = np.zeros((6, 2), np.float32)
    plain = plain_stack(1)
    plain.reset()
    for _ in range(EPISODE):
        _, _, dones, infos = plain.step(actions)
    assert dones.all()
    assert not any("TimeLimit.truncated" in info for info in infos)  # reads as a termination

    env, _, _ = raw_reset(3)
    venv = closing(make_parallel_vec_env(1, ENV_KWARGS, seed=3))
    venv.reset()
    for t in range(1, EPISODE + 1):
        _, _, dones, infos = venv.step(actions)
        raw_obs, _, _, _, _ = env.step(copy_actions(env, actions, 0))
        last = t == EPISODE
        np.testing.assert_array_equal(dones, np.full(6, last))
        assert [info["TimeLimit.truncated"] for info in infos] == [last] * 6
    for k, agent in enumerate(env.possible_agents):
        np.testing.assert_array_equal(infos[k]["terminal_observation"], raw_obs[agent])

    # a termination is not a timeout (a huge hideout radius ends the first step)
    venv = closing(make_parallel_vec_env(1, {"max_timesteps": EPISODE, "hideout_radius": 1e5}, seed=3))
    venv.reset()
    _, _, dones, infos = venv.step(actions)
    assert dones.all()
    assert [info["TimeLimit.truncated"] for info in infos] == [False] * 6


# -- copies' seeds -----------------------------------------------------------------------------
def test_defect3_copies_are_not_clones(closing):
    env, _, _ = raw_reset(0)  # an env that has been used: its clones share its RNG state
    plain = plain_stack(2, env=env)
    obs = plain.reset()
    np.testing.assert_array_equal(obs[:6], obs[6:])  # both copies play the same episode
    obs, _, _, _ = plain.step(np.zeros((12, 2), np.float32))
    np.testing.assert_array_equal(obs[:6], obs[6:])

    venv = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=0))
    obs = venv.reset()
    assert not np.array_equal(obs[:6], obs[6:])
    for c in range(2):
        np.testing.assert_array_equal(obs[c * 6 : (c + 1) * 6], raw_reset(c)[1])


# -- final-step infos --------------------------------------------------------------------------
def test_defect4_final_step_infos_survive_auto_reset(closing):
    actions = random_actions(EPISODE, 6, seed=1)
    env, _, _ = raw_reset(2)
    for a in actions:
        _, _, _, _, final_infos = env.step(copy_actions(env, a, 0))
    next_obs, next_infos = env.reset()  # MarkovVectorEnv's auto-reset: no seed
    agent = env.possible_agents[0]
    final_pos, next_pos = final_infos[agent]["evader_position"], next_infos[agent]["evader_position"]
    assert not np.array_equal(final_pos, next_pos)

    plain = plain_stack(1)
    plain.venv.reset(seed=2)  # the SB3 wrapper can't seed
    for a in actions:
        _, _, _, infos = plain.step(a)
    np.testing.assert_array_equal(infos[0]["evader_position"], next_pos)  # clobbered
    assert infos[0]["t"] == 0

    venv = closing(make_parallel_vec_env(1, ENV_KWARGS, seed=2))
    venv.reset()
    for a in actions:
        obs, _, _, infos = venv.step(a)
    for k, agent in enumerate(env.possible_agents):
        np.testing.assert_array_equal(infos[k]["evader_position"], final_infos[agent]["evader_position"])
        np.testing.assert_array_equal(infos[k]["detected_by"], final_infos[agent]["detected_by"])
        assert infos[k]["t"] == EPISODE
        assert infos[k]["episode_metrics"] == final_infos[agent]["episode_metrics"]
        np.testing.assert_array_equal(
            venv.reset_infos[k]["evader_position"], next_infos[agent]["evader_position"]
        )
        assert venv.reset_infos[k]["t"] == 0
        np.testing.assert_array_equal(obs[k], next_obs[agent])


# -- SB3 ---------------------------------------------------------------------------------------
def _td3(venv, **kwargs):
    from stable_baselines3 import TD3

    return TD3(
        "MlpPolicy",
        venv,
        learning_starts=12,
        buffer_size=100,
        batch_size=8,
        policy_kwargs=dict(net_arch=[8]),
        device="cpu",
        **kwargs,
    )


def test_td3_learns_and_replay_buffer_gets_timeouts(closing):
    short = {"max_timesteps": 5}
    expected = np.zeros((10, 6), dtype=np.float32)  # 60 timesteps = 10 steps of 6 rows
    expected[[4, 9]] = 1.0  # truncated at steps 5 and 10

    plain = plain_stack(1, **short)
    model = _td3(plain).learn(total_timesteps=60)
    np.testing.assert_array_equal(model.replay_buffer.dones[:10], expected)
    np.testing.assert_array_equal(model.replay_buffer.timeouts[:10], np.zeros_like(expected))  # defect

    venv = closing(make_parallel_vec_env(1, short))
    model = _td3(venv, seed=0).learn(total_timesteps=60)
    assert model.replay_buffer.pos == 10
    np.testing.assert_array_equal(model.replay_buffer.dones[:10], expected)
    np.testing.assert_array_equal(model.replay_buffer.timeouts[:10], expected)


# -- subprocesses ------------------------------------------------------------------------------
def test_subprocesses_match_in_process(closing):
    # SuperSuit: subprocess p gets seed + p, its copy j seed + p + j, so copies 1 and 2 collide
    plain = closing(plain_stack(4, num_cpus=2))
    obs, infos = plain.venv.reset(seed=10)
    np.testing.assert_array_equal(obs[6:12], obs[12:18])
    assert len(infos) == 2  # reset infos come back per process, still compressed

    procs = closing(make_parallel_vec_env(4, ENV_KWARGS, seed=10, num_cpus=2))
    local = closing(make_parallel_vec_env(4, ENV_KWARGS, seed=10))
    assert (procs.n_agents, procs.n_copies, procs.possible_agents) == (6, 4, local.possible_agents)
    assert procs.layout == local.layout
    assert procs.get_attr("render_mode") == [None] * 24

    np.testing.assert_array_equal(procs.reset(), local.reset())
    for c in range(4):
        np.testing.assert_array_equal(
            procs.reset_infos[c * 6]["evader_position"],
            raw_reset(10 + c)[2][local.possible_agents[0]]["evader_position"],
        )

    def keyed(infos, key):
        return np.stack([info[key] for info in infos])

    for a in random_actions(EPISODE + 2, 24, seed=2):
        obs_p, rew_p, done_p, infos_p = procs.step(a)
        obs_l, rew_l, done_l, infos_l = local.step(a)
        np.testing.assert_array_equal(obs_p, obs_l)
        np.testing.assert_array_equal(rew_p, rew_l)
        np.testing.assert_array_equal(done_p, done_l)
        for key in ("evader_position", "t", "TimeLimit.truncated"):
            np.testing.assert_array_equal(keyed(infos_p, key), keyed(infos_l, key))
        np.testing.assert_array_equal(
            keyed(procs.reset_infos, "evader_position"), keyed(local.reset_infos, "evader_position")
        )
        if done_l.any():
            np.testing.assert_array_equal(
                keyed(infos_p, "terminal_observation"), keyed(infos_l, "terminal_observation")
            )
    assert done_l.sum() == 0 and infos_l[0]["t"] == 2  # went through one auto-reset

    procs.close()
    assert not any(p.is_alive() for p in procs.venv.procs)


def test_exit_without_close_does_not_hang():
    # SuperSuit's subprocesses are not daemons: multiprocessing waits for them at exit forever
    script = "import fugitive_escape as fe, supersuit as ss\n{}\nv.reset()\nprint('done')"
    plain = "v = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(fe.parallel_env(max_timesteps=20)), 2, num_cpus=2, base_class='stable_baselines3').venv"
    ours = "from sb3_pmc.common.vec_env import make_parallel_vec_env\nv = make_parallel_vec_env(2, {'max_timesteps': 20}, seed=0, num_cpus=2)"
    with pytest.raises(subprocess.TimeoutExpired):
        subprocess.run([sys.executable, "-c", script.format(plain)], capture_output=True, timeout=5)
    result = subprocess.run(
        [sys.executable, "-c", script.format(ours)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "done"


# -- bad input ----------------------------------------------------------------------------------
def _with(value: float, at: int) -> np.ndarray:
    """A zero batch of 12 rows x 2 with ``value`` at flat index ``at``."""
    batch = np.zeros(24)
    batch[at] = value
    return batch.reshape(12, 2)


BAD_BATCHES = [  # for 2 copies x 6 agents = 12 rows
    # was "Output array is the wrong shape" from deep inside SuperSuit
    (np.zeros((12, 3)), r"must have shape \(12, 2\) .* got shape \(12, 3\)"),
    (np.zeros((6, 2)), r"must have shape \(12, 2\) .* got shape \(6, 2\)"),
    (np.zeros(24), r"must have shape \(12, 2\) .* got shape \(24,\)"),
    (np.zeros((12, 2), dtype=complex) + 1j, r"real numbers, got dtype complex128"),  # was cast
    (np.full((12, 2), "0.1"), r"real numbers, got dtype <U3"),
    (_with(np.nan, 15), r"NaN or inf: row 7 \(copy 1, agent 'party_1'\)"),
    (_with(np.inf, 0), r"NaN or inf: row 0 \(copy 0, agent 'party_0'\)"),
]


@pytest.mark.parametrize("num_cpus", [0, 2], ids=["in_process", "subprocesses"])
def test_bad_action_batches_are_refused_here_and_the_vec_env_stays_usable(closing, num_cpus):
    # subprocesses: a NaN used to end the worker (ConnectionResetError on the next call)
    venv = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=4, num_cpus=num_cpus))
    local = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=4)) if num_cpus else None
    venv.reset()
    steps = random_actions(2, 12, seed=3)
    venv.step(steps[0])
    for batch, message in BAD_BATCHES:
        with pytest.raises(ValueError, match=message):
            venv.step(batch)
    obs, _, _, infos = venv.step(steps[1])  # nothing stepped on a refused batch
    assert infos[0]["t"] == 2
    if local is not None:
        local.reset()
        local.step(steps[0])
        np.testing.assert_array_equal(obs, local.step(steps[1])[0])


def test_after_an_error_inside_a_subprocess_the_vec_env_says_it_is_unusable(closing, monkeypatch):
    from fugitive_escape.env import FugitiveEscapeEnv

    original = FugitiveEscapeEnv.step

    def fails_at_t1(self, actions):
        if self.world.t == 1:
            raise RuntimeError("boom in the env")
        return original(self, actions)

    monkeypatch.setattr(FugitiveEscapeEnv, "step", fails_at_t1)  # the forked children inherit it
    venv = closing(make_parallel_vec_env(2, ENV_KWARGS, seed=0, num_cpus=2))
    venv.reset()
    actions = np.zeros((12, 2), dtype=np.float32)
    venv.step(actions)
    with pytest.raises(RuntimeError, match="boom in the env"):
        venv.step(actions)
    with pytest.raises(RuntimeError, match=r"unusable: .*\(RuntimeError: boom in the env\).* make a new one"):
        venv.step(actions)  # was ConnectionResetError / BrokenPipeError


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"n_copies": True}, TypeError, "n_copies must be an int, got bool True"),
        ({"n_copies": 2.0}, TypeError, "n_copies must be an int, got float"),
        ({"n_copies": 0}, ValueError, "n_copies must be an int >= 1, got 0"),
        ({"num_cpus": False}, TypeError, "num_cpus must be an int, got bool"),
        ({"num_cpus": -1}, ValueError, "num_cpus must be an int >= 0"),
        ({"seed": -1}, ValueError, "seed must be an int >= 0, got -1"),  # a subprocess would die of it
        ({"seed": 1.5}, TypeError, "seed must be an int, got float 1.5"),  # was silently seed 1
        ({"seed": True}, TypeError, "seed must be an int, got bool"),
        ({"env_kwargs": ["max_timesteps"]}, TypeError, "env_kwargs must be a dict or None"),
        ({"env_id": 3}, TypeError, "env_id must be a registered id"),
    ],
)
def test_bad_make_vec_env_arguments_are_named(kwargs, error, message):
    with pytest.raises(error, match=message):
        make_parallel_vec_env(**kwargs)


def test_numpy_ints_are_ints_and_seed_checks_its_argument(closing):
    venv = closing(make_parallel_vec_env(np.int64(1), ENV_KWARGS, seed=np.int32(5), num_cpus=np.int64(0)))
    assert venv.n_copies == 1 and venv.seed(np.int64(3))[0] == 3
    with pytest.raises(ValueError, match="seed must be an int >= 0, got -3"):
        venv.seed(-3)
