"""Short runs say what they will not train: a run that ends at or before ``learning_starts``
(or ``actor_learning_starts``) prints one warning line before it starts, with the numbers in
env steps, and what the line says is what the model did (its gradient-step count)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from sb3_pmc.maddpg import MADDPG
from sb3_pmc.train import main as train_main

NAME = "FugitiveEscape-v0-Detections"
# 2 copies, train_freq 8 env steps: rollouts of 4 VecEnv steps = 8 env steps
TINY = {
    "n_timesteps": 240,
    "n_envs": 2,
    "env_kwargs": {"max_timesteps": 30},
    "learning_rate": 1e-3,
    "buffer_size": 1000,
    "learning_starts": 30,
    "batch_size": 16,
    "train_freq": 8,
    "gradient_steps": 1,
    "noise_type": "normal",
    "noise_std": 0.3,
    "policy_kwargs": {"net_arch": [8], "features_extractor": {"variant": "detections"}},
}
NO_STEP = (
    "warning: n_timesteps {n} <= learning_starts 30 (env steps): the run ends before updates start, so it "
    "takes {what} (its actions are uniform random until 30 env steps); give -n > 30 or a smaller learning_starts"
)


def run(tmp_path: Path, n: int, **changes) -> tuple[Path, int]:
    """Train the tiny block for ``n`` env steps; return the run folder and its gradient steps."""
    conf = tmp_path / "tiny.yml"
    conf.write_text(yaml.safe_dump({NAME: {**TINY, **changes}}))
    run_dir = train_main(
        ["--env", NAME, "-conf", str(conf), "-f", str(tmp_path / "logs"), "--seed", "0", "-n", str(n),
         "--eval-freq", "-1", "--verbose", "0", "--no-progress"]
    )  # fmt: skip
    return run_dir, MADDPG.load(run_dir / f"{NAME}.zip")._n_updates


@pytest.mark.parametrize(
    ("n", "what", "updates"),
    [
        (24, "no gradient step", 0),  # the last rollout ends at 24 <= 30
        (30, "gradient steps only after its last rollout (at 32 env steps)", 1),  # 32 > 30: one burst
    ],
)
def test_a_run_shorter_than_learning_starts_says_so_before_it_starts(tmp_path, capsys, n, what, updates):
    _, n_updates = run(tmp_path, n)
    err = capsys.readouterr().err.splitlines()
    assert [line for line in err if line.startswith("warning:")] == [NO_STEP.format(n=n, what=what)]
    assert n_updates == updates


def test_a_run_shorter_than_actor_learning_starts_says_the_actors_never_update(tmp_path, capsys):
    _, n_updates = run(tmp_path, 48)  # rollouts end at 32, 40, 48: one update each, no warning
    assert n_updates == 3 and "warning:" not in capsys.readouterr().err
    _, n_updates = run(tmp_path, 48, actor_learning_starts=100)
    assert n_updates == 3  # the critics learn
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert err == [
        "warning: n_timesteps 48 <= actor_learning_starts 100 (env steps): only the critics learn, the actors "
        "take no actor step; give -n > 100 or a smaller actor_learning_starts"
    ]


def test_the_warning_is_computed_from_the_block_alone():
    from sb3_pmc.zoo.config import update_warnings

    block = {"n_timesteps": 10_000, "learning_starts": 10_000, "n_envs": 8, "train_freq": 64}
    assert update_warnings(block) == [
        "n_timesteps 10000 <= learning_starts 10000 (env steps): the run ends before updates start, so it takes "
        "gradient steps only after its last rollout (at 10048 env steps) (its actions are uniform random until "
        "10000 env steps); give -n > 10000 or a smaller learning_starts"
    ]
    assert update_warnings({**block, "n_timesteps": 3000})[0].startswith(
        "n_timesteps 3000 <= learning_starts 10000 (env steps): the run ends before updates start, so it takes "
        "no gradient step ("
    )
    assert update_warnings({**block, "n_timesteps": 10_001}) == []
    # the shipped residual block: the actors wait for 500 k env steps
    residual = {**block, "n_timesteps": 300_000, "actor_learning_starts": 500_000}
    assert update_warnings(residual) == [
        "n_timesteps 300000 <= actor_learning_starts 500000 (env steps): only the critics learn, the actors "
        "take no actor step; give -n > 500000 or a smaller actor_learning_starts"
    ]
    # [k, episode] rollouts: judged by n_timesteps alone
    assert update_warnings({**block, "train_freq": [1, "episode"], "n_timesteps": 9000}) == [
        "n_timesteps 9000 <= learning_starts 10000 (env steps): the run ends before updates start, so it takes "
        "no gradient step before its last rollout (its actions are uniform random until 10000 env steps); "
        "give -n > 10000 or a smaller learning_starts"
    ]
