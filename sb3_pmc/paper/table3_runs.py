"""One Table 3 training run: its command, run folder, record; shared by the pipeline
(:mod:`sb3_pmc.paper.table3`, one thread pool) and the queue of many workers
(:mod:`sb3_pmc.paper.table3_queue`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_pmc.common.cli import run_logged
from sb3_pmc.evaluation.evaluation import EVAL_SEED, evaluate_policy_episodes, resolve_team

ENV_ID = "FugitiveEscape-v0"
#: learning rows: (maddpg.yml variant, Table 3 label, filter checkpoint stem or None)
LEARNING_ROWS: tuple[tuple[str, str, str | None], ...] = (
    ("BaseObs", "BaseObs+MADDPG", None),
    ("Detections", "Detections+MADDPG", None),
    ("FC-Random", "FC(Random)+MADDPG", "fc_random"),
    ("FC-Heu", "FC(Heu)+MADDPG", "fc_heuristic"),
    ("PMC-Random", "PMC(Random)+MADDPG", "pmc_random"),
    ("PMC-Heu", "PMC(Heu)+MADDPG", "pmc_heuristic"),
    # not the paper's: its observation departs (the last detection, 50-cell offsets)
    ("PMC-Heu-Lead", "PMC(Heu)+LastDet@50c+MADDPG", "pmc_heuristic"),
    # ... and each agent's reward z-scored at sampling (the authors' normalisation): the best
    # configuration without a scripted prior in results/learning_ablation.md
    ("PMC-Heu-Lead-RewardNorm", "PMC(Heu)+LastDet@50c+RewardNorm+MADDPG", "pmc_heuristic"),
    # ... residual actors on the PMC(Heu)+Highest-Prob rule
    ("PMC-Heu-Residual", "PMC(Heu)+LastDet@50c+Residual(Highest-Prob)+MADDPG", "pmc_heuristic"),
    # ... plain actors cloned from that rule, then MADDPG with TD3+BC's anchor: no rule at act time
    ("PMC-Heu-Cloned", "PMC(Heu)+LastDet@50c+RewardNorm+Cloned(Highest-Prob)+TD3BC+MADDPG", "pmc_heuristic"),
    # ... residual actors bounded to 0.2 around the rule (the action as the env executes it)
    ("PMC-Heu-Bounded", "PMC(Heu)+LastDet@50c+BoundedResidual(Highest-Prob)+MADDPG", "pmc_heuristic"),
    # ... trained on a distribution of maps (map 0 and maps 10-19; the generalisation grid's
    # unseen maps 1-5 are not among them)
    (
        "PMC-Heu-Bounded-Maps",
        "PMC(Heu)+LastDet@50c+BoundedResidual(Highest-Prob)+Maps+MADDPG",
        "pmc_heuristic",
    ),
    # ... against several evaders (beyond the paper; Table 3 of that env: --env-kwargs n_evaders:N)
    ("PMC-Heu-Bounded-2Evaders", "PMC(Heu)+LastDet@50c+BoundedResidual(Split)+MADDPG", "pmc_heuristic"),
    ("PMC-Heu-Bounded-3Evaders", "PMC(Heu)+LastDet@50c+BoundedResidual(Split)+MADDPG", "pmc_heuristic"),
)


def model_path(run: Path, variant: str) -> Path:
    """The model a row is evaluated with: ``best_model.zip`` (validation seeds), else the final one."""
    best = run / "best_model.zip"
    return best if best.is_file() else run / f"{ENV_ID}-{variant}.zip"


def train_command(
    variant: str,
    seed: int,
    work: Path,
    n_steps: int,
    learning_starts: int,
    conf: Path,
    filt: str | None,
    actor_learning_starts: int = 0,
) -> list[str]:
    """The ``python -m sb3_pmc.train`` command line of one run."""
    interval = max(1, n_steps // 5)
    cmd = [
        sys.executable, "-m", "sb3_pmc.train", "--algo", "maddpg", "--env", ENV_ID, "--variant", variant,
        "-conf", str(conf), "--seed", str(seed), "-n", str(n_steps), "-f", str(work / "logs" / f"seed_{seed}"),
        "-tb", str(work / "tensorboard"), "--eval-freq", str(interval), "--save-freq", str(interval),
        "--num-threads", "1", "--no-progress", "--verbose", "0",
    ]  # fmt: skip
    params = [f"learning_starts:{learning_starts}"]
    if actor_learning_starts:
        params.append(f"actor_learning_starts:{actor_learning_starts}")
    if filt:  # the checkpoints of stage 1, wherever --work puts them
        params.append(f"policy_kwargs.features_extractor.filter_checkpoint:{work / 'filters' / f'{filt}.pt'}")
    return [*cmd, "-params", *params]


def run_dir_of(work: Path, variant: str, seed: int) -> Path | None:
    """The newest run folder of ``variant`` / ``seed`` (``None`` before the first)."""
    from sb3_pmc.zoo.experiment import get_latest_run_id

    log_path = work / "logs" / f"seed_{seed}" / "maddpg"
    name = f"{ENV_ID}-{variant}"
    run_id = get_latest_run_id(log_path, name)
    return log_path / f"{name}_{run_id}" if run_id else None


def _run_length(run: Path, name: str) -> int | None:
    """The ``n_timesteps`` (env steps) a run was started for, from its ``config.yml``."""
    import yaml

    config = run / name / "config.yml"
    if not config.is_file():
        return None
    return int((yaml.safe_load(config.read_text()) or {}).get("n_timesteps", -1))


def run_block(
    conf: Path,
    variant: str,
    n_steps: int,
    learning_starts: int,
    filt: Path | None,
    actor_learning_starts: int = 0,
) -> dict[str, Any]:
    """The validated ``maddpg.yml`` block of one run after its overrides (what defines it)."""
    from sb3_pmc.zoo.config import apply_overrides, load_config_file, select_block, validate_hyperparams

    name = f"{ENV_ID}-{variant}"
    overrides: dict[str, Any] = {"n_timesteps": n_steps, "learning_starts": learning_starts}
    if actor_learning_starts:
        overrides["actor_learning_starts"] = actor_learning_starts
    if filt is not None:
        overrides["policy_kwargs.features_extractor.filter_checkpoint"] = str(filt)
    block = apply_overrides(select_block(load_config_file(conf), name, conf), overrides)
    return validate_hyperparams(block, f"{conf} [{name}]")


@dataclass(frozen=True)
class TrainingJob:
    """One (variant, seed) of Table 3: its command, log, length and record key."""

    variant: str
    seed: int
    cmd: list[str]
    work: Path
    log: Path
    n_steps: int
    key: str
    #: the env of Table 3's episodes (default: the paper's game; e.g. ``{"n_evaders": 2}``)
    env_kwargs: dict[str, Any] = field(default_factory=dict)


def _evaluate_run(job: TrainingJob, run: Path, n_episodes: int) -> tuple[Path, list[dict[str, Any]], int]:
    """Table 3's episodes for one run's model (``best_model.zip`` if there is one), and the
    env steps that model had trained for."""
    from fugitive_escape.config import FugitiveConfig

    path = model_path(run, job.variant)
    _, model = resolve_team(str(path), FugitiveConfig.from_kwargs(**job.env_kwargs), 0)
    episodes = evaluate_policy_episodes(model, n_episodes, EVAL_SEED, job.env_kwargs or None, progress=False)
    return path, episodes, int(model.num_timesteps // model.n_agents)


def run_one(job: TrainingJob, records: Path, n_episodes: int) -> dict[str, Any]:
    """Train (or resume, or reuse) one run (a :class:`TrainingJob`), evaluate it on Table 3's episodes and write its
    record; a matching record means neither happens again."""
    from sb3_pmc.paper import table3_records

    rec_path = table3_records.record_path(records, job.variant, job.seed)
    record = table3_records.read_record(rec_path, job.key)
    if record is not None:
        return {**record, "from_record": str(rec_path)}
    run = run_dir_of(job.work, job.variant, job.seed)
    name = f"{ENV_ID}-{job.variant}"
    if run is not None and _run_length(run, name) != job.n_steps:
        run = None  # a run of another budget: start a new one beside it
    cmd = list(job.cmd)
    if run is not None and (run / f"{name}.zip").is_file():
        wall = 0.0  # trained by an earlier command, never recorded
    else:
        if run is not None and any(run.glob("rl_model_*_steps.zip")):
            cmd = [*cmd, "--resume"]  # an interrupted run goes on from its last checkpoint
        wall = run_logged(cmd, job.log, f"training {name} seed {job.seed}")
        run = run_dir_of(job.work, job.variant, job.seed)
    evaluated, episodes, evaluated_steps = _evaluate_run(job, run, n_episodes)
    record = table3_records.make_record(
        job.key, job.variant, job.seed, job.n_steps, run, evaluated, evaluated_steps, episodes, wall, cmd
    )
    table3_records.write_record(records, record)
    return {**record, "from_record": None}
