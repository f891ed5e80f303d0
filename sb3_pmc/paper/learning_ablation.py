"""Which training change helps the learned team: ``python -m sb3_pmc.learning_ablation``.

Trains PMC(Heu)+MADDPG (the YAML's default block, with the refitted filter
``pretrained/pmc_heuristic.pt``) with each change of :data:`CONFIGS` alone and all together,
``--seeds`` training seeds each, at one env-step budget (``--steps``), as
``python -m sb3_pmc.train`` subprocesses (``--jobs`` at a time, one torch thread each).
Every run evaluates on validation episodes only (the training loop's seeds
``VALIDATION_SEED + i``, never Table 3's evaluation seeds) ``--evals`` times.

Each finished run leaves a small record, ``<records>/<config>_s<seed>.json``: its validation
curve (detection rate, team reward, closest distance at every evaluation), wall time,
throughput, the exact overrides and a key over everything that defines the run (block after
overrides, budget, seed, evaluation settings). A run whose record matches is not trained
again; an interrupted run resumes from its last checkpoint (``--resume`` of the training
CLI); ``--time-limit`` stops starting new runs. Records are what travels between sessions and
machines (commit them); run folders and replay buffers stay in ``--work``.

When records exist, ``<out>/learning_ablation.{md,csv,json}`` (mean +- std over seeds of the
final and the best validation detection rate, and of the team reward; the seed count per
row) and ``<out>/figures/learning_ablation.png`` (validation detection-rate curves, mean and
spread over seeds) are written from them, each file saying which command, git revision and
machine produced it.
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.cli import run_logged
from sb3_pmc.common.provenance import provenance, write_table_files
from sb3_pmc.common.records import file_sha256, payload_key, read_record, text_key, write_record
from sb3_pmc.common.report import markdown_table, mean_std, produced_by
from sb3_pmc.paper.table3_records import validation_curve

ENV_ID = "FugitiveEscape-v0"
BLOCK = "PMC-Heu"
FILTER = "pretrained/pmc_heuristic.pt"
_FE = "policy_kwargs.features_extractor"
#: the authors' exploration (their OUNoise: theta 0.15, sigma 15, dt 1, output x 0.1 -> 0
#: linearly over 75% of training)
AUTHORS_NOISE = (
    "noise_type:ou-discrete",
    "noise_std:lin_0.1",
    "noise_decay_fraction:0.75",
    "noise_theta:0.15",
    "noise_sigma:15.0",
)
LAST_DETECTION = (f"{_FE}.append_last_detection:true",)
OFFSETS_50 = (f"{_FE}.offset_unit:50.0",)
#: ... squashed by their length, direction kept (``offset_squash: radial``)
RADIAL = (f"{_FE}.offset_squash:radial",)
SPEED_NOISE = ("noise_per_agent:speed",)
REWARD_NORM = ("normalize_rewards:true",)
COMPACT_CRITIC = ("policy_kwargs.critic_input:compact",)
#: heads on one observation trunk shared by the agents, actions at the second layer (a
#: cheaper update, item 4 of the learning issue; SharedTrunkQ)
SHARED_TRUNK = ("policy_kwargs.critic_trunk:shared",)
#: residual actors on the PMC(Heu)+Highest-Prob rule (the extractor appends its action)
RESIDUAL = (f"{_FE}.prior_action:top_gaussian",)
#: the critics learn alone for the first 100 k env steps
BURN_IN = ("actor_learning_starts:100000",)
#: the filter fitted during training on the true evader positions (the authors' practice)
ONLINE_FILTER = ("online_filter:{}",)
#: ... from random weights: no warm-start data at all
SCRATCH_FILTER = (f"{_FE}.filter_init:random",)
#: ... with half of every filter batch rehearsed from the warm-start data (the heuristic
#: team's training episodes: ``python -m sb3_pmc.bench filters`` collects them)
ONLINE_REHEARSAL = ("online_filter:{rehearsal: data/heuristic_train, rehearsal_fraction: 0.5}",)
#: ... at a tenth of the offline learning rate
ONLINE_SLOW = ("online_filter:{learning_rate: 1.0e-4}",)
ONLINE_REHEARSAL_SLOW = (
    "online_filter:{rehearsal: data/heuristic_train, rehearsal_fraction: 0.5, learning_rate: 1.0e-4}",
)
#: ... rehearsed, and read by the team only once a check accepts it (better on held-out own
#: states, no worse than the start on held-out warm-start episodes; every 25 learner steps)
ONLINE_REHEARSAL_GATED = (
    "online_filter:{rehearsal: data/heuristic_train, rehearsal_fraction: 0.5, accept_every: 25}",
)
#: ... at lr 1e-4 (at the offline rate no check in a 300 k run accepted: every candidate fell
#: below the start on the held-out warm-start episodes)
ONLINE_REHEARSAL_SLOW_GATED = (
    "online_filter:{rehearsal: data/heuristic_train, rehearsal_fraction: 0.5, learning_rate: 1.0e-4, "
    "accept_every: 25}",
)
#: ... with batches of 1024 at lr 3e-5: a smaller random walk away from the start, which at
#: lr 1e-4 and batches of 128 cost 0.13-0.22 LL on the warm-start data and so every check
ONLINE_REHEARSAL_GATED_LARGE_BATCH = (
    "online_filter:{rehearsal: data/heuristic_train, rehearsal_fraction: 0.5, learning_rate: 3.0e-5, "
    "batch_size: 1024, accept_every: 25}",
)
#: the filter fitted one step ahead, where detection is checked (python -m sb3_pmc.filter_ahead
#: writes it; a departure: the paper's filters estimate the current position)
AHEAD_FILTER = (f"{_FE}.filter_checkpoint:data/filters/pmc_heuristic_ahead1.pt",)
#: a distribution of maps: each training episode on one of ten maps (seeds 10-19; the
#: generalisation grid's unseen maps are 1-5, so none of them is trained on)
MAP_POOL = ("env_kwargs.map_seeds:[10, 11, 12, 13, 14, 15, 16, 17, 18, 19]",)
#: ... and map 0 (the validation episodes' map) among them, as the Table 3 block
#: FugitiveEscape-v0-PMC-Heu-Bounded-Maps has it
MAP_POOL_WITH_0 = ("env_kwargs.map_seeds:[0, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]",)
#: the paper's BaseObs observation: no filter (so the block's filter checkpoint is not named)
BASE_OBS = (f"{_FE}:{{variant: base}}",)
#: the critics learn on the action the env executes (the unit-disc rule; the learning issue's item 3)
EXECUTED_ACTIONS = ("action_rule:unit_disc",)
#: before learning_starts the team acts with its policy plus noise, not uniformly (item 4)
POLICY_WARMUP = ("warmup:policy",)
#: the warm-up is the PMC(Heu)+Highest-Prob rule's team (+ noise): the buffer holds its actions
RULE_WARMUP = (f"warmup:highest-prob:{FILTER}",)
#: plain actors cloned from the rule's warm-up (3 000 supervised steps when updates start),
#: then the critics learn alone for 100 k env steps; no rule at act time
BEHAVIOUR_CLONING = (*RULE_WARMUP, "bc_steps:3000", *BURN_IN)
#: ... from 5x the warm-up (50 k env steps of the rule) with 10 000 supervised steps
LONG_CLONING = (*BEHAVIOUR_CLONING, "learning_starts:50000", "bc_steps:10000")
#: ... kept near the buffer's actions by TD3+BC's loss (Fujimoto & Gu 2021)
BC_ANCHOR = ("bc_alpha:2.5",)
#: the critics also read the evader's true position and velocity (training only; item 2)
PRIVILEGED_CRITIC = ("privileged_critic:true",)
#: a residual that cannot wreck its rule (item 5): at most 0.2 from the prior action, the sum
#: scaled into the unit disc as the env executes it, with a straight-through gradient
BOUNDED_RESIDUAL = ("policy_kwargs.residual_scale:0.2", "policy_kwargs.residual_squash:disc_st")
#: the critics' targets from 5-step returns (item 1: what keeps more updates stable)
N_STEP = ("n_steps:5",)
#: ... with layer norm in the critics and 4x the updates (8 per 64 env steps): a high
#: replay ratio with the stabilisers item 1 names
STABLE_UPDATES = (*N_STEP, "policy_kwargs.critic_layer_norm:true", "gradient_steps:8")
#: name -> ``-params`` overrides of the PMC-Heu block (the first is the default)
CONFIGS: dict[str, tuple[str, ...]] = {
    "default": (),
    "last_detection": LAST_DETECTION,
    "offsets_50c": OFFSETS_50,
    "lead": LAST_DETECTION + OFFSETS_50,
    "authors_noise": AUTHORS_NOISE,
    "speed_noise": SPEED_NOISE,
    "reward_norm": REWARD_NORM,
    "compact_critic": COMPACT_CRITIC,
    # the lead inputs with noise the helicopter can hover in (its diagnostics: it detects on
    # 2% of airborne steps with the parties' noise in action units, 12.7 cells > its r100)
    "lead_speed_noise": LAST_DETECTION + OFFSETS_50 + SPEED_NOISE,
    # which of the others lifts "all" above "lead" (neither helps the default alone)
    "lead_authors_noise": LAST_DETECTION + OFFSETS_50 + AUTHORS_NOISE,
    "lead_reward_norm": LAST_DETECTION + OFFSETS_50 + REWARD_NORM,
    "lead_residual": LAST_DETECTION + OFFSETS_50 + RESIDUAL,
    # ... with the critics learning alone for the first 100 k env steps (a burn-in)
    "lead_residual_burnin": LAST_DETECTION + OFFSETS_50 + RESIDUAL + BURN_IN,
    # ... and TD3+BC's anchor: the residual leaves 0 only where the critic's gain outweighs it
    "lead_residual_anchor": LAST_DETECTION + OFFSETS_50 + RESIDUAL + BURN_IN + ("residual_alpha:2.5",),
    "all": LAST_DETECTION + OFFSETS_50 + AUTHORS_NOISE + SPEED_NOISE + REWARD_NORM + COMPACT_CRITIC,
    # beyond the paper: the filter refined online from the pretrained PMC(Heu), or learned
    # online from scratch (no heuristic data); the paper's observation otherwise
    "online_refine": ONLINE_FILTER,
    # ... and no filter at all (the paper's BaseObs row), the floor both online starts rise from
    "baseobs": BASE_OBS,
    "online_scratch": ONLINE_FILTER + SCRATCH_FILTER,
    # ... refined so that it does not forget (the filters issue, item 3): rehearsing the
    # warm-start data, a smaller learning rate, both
    "online_refine_rehearsal": ONLINE_REHEARSAL,
    "online_refine_slow": ONLINE_SLOW,
    "online_refine_rehearsal_slow": ONLINE_REHEARSAL_SLOW,
    "online_refine_rehearsal_gated": ONLINE_REHEARSAL_GATED,
    "online_refine_rehearsal_slow_gated": ONLINE_REHEARSAL_SLOW_GATED,
    "online_refine_rehearsal_gated_large_batch": ONLINE_REHEARSAL_GATED_LARGE_BATCH,
    # ... with updates from 2 000 env steps, as Table 3 at budget 0.2 scales learning_starts
    # (its runs of this block reach 0.26 on Table 3's episodes, this ablation 0.58)
    "lead_reward_norm_ls2000": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + ("learning_starts:2000",),
    # the best configuration without a prior, on the one-step-ahead filter (item 1b)
    "lead_reward_norm_ahead": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + AHEAD_FILTER,
    # ... and teams trained on a distribution of maps (python -m sb3_pmc.generalisation
    # compares them with the same configs trained on the one map)
    "lead_reward_norm_map_pool": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + MAP_POOL,
    # a cheaper update: does the shared critic trunk learn as well (the paper's observation,
    # and the shipped residual configuration)?
    "shared_trunk": SHARED_TRUNK,
    "lead_residual_anchor_trunk": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + ("residual_alpha:2.5",)
    + SHARED_TRUNK,
    "lead_residual_anchor_map_pool": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + ("residual_alpha:2.5",)
    + MAP_POOL,
    # the best configuration without a prior, its critics on the executed actions
    "lead_reward_norm_executed": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + EXECUTED_ACTIONS,
    # residual actors whose warm-up is their rule (+ noise), not uniform random actions
    "lead_residual_warmup": LAST_DETECTION + OFFSETS_50 + RESIDUAL + POLICY_WARMUP,
    # plain actors that start as a network copy of the rule (behaviour cloning on its warm-up),
    # then MADDPG with TD3+BC's anchor, or without it
    "lead_bc_anchor": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + BEHAVIOUR_CLONING + BC_ANCHOR,
    "lead_bc": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + BEHAVIOUR_CLONING,
    # ... cloned from 5x the warm-up (50 k env steps of the rule) with 10 000 supervised steps
    "lead_bc_anchor_long": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + LONG_CLONING + BC_ANCHOR,
    # the best configuration without a prior, its critics told the evader's true state (CTDE)
    "lead_reward_norm_privileged": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + PRIVILEGED_CRITIC,
    # the lead offsets squashed by their length, their direction kept (per component, far
    # offsets read as diagonals): for MADDPG alone, and for the cloned actors
    "lead_radial_reward_norm": LAST_DETECTION + OFFSETS_50 + RADIAL + REWARD_NORM,
    "lead_radial_bc_anchor_long": LAST_DETECTION
    + OFFSETS_50
    + RADIAL
    + REWARD_NORM
    + LONG_CLONING
    + BC_ANCHOR,
    # the long-cloned actors' RL phase: its critics told the evader's true state, or a 5x
    # stronger anchor (alpha 0.5: Q's weight against the distance to the buffer's actions)
    "lead_bc_anchor_long_privileged": LAST_DETECTION
    + OFFSETS_50
    + REWARD_NORM
    + LONG_CLONING
    + BC_ANCHOR
    + PRIVILEGED_CRITIC,
    "lead_bc_long_alpha05": LAST_DETECTION + OFFSETS_50 + REWARD_NORM + LONG_CLONING + ("bc_alpha:0.5",),
    # residual actors bounded to 0.2 around their rule: without the anchor (against
    # lead_residual_burnin) and with it (against lead_residual_anchor)
    "lead_residual_bounded": LAST_DETECTION + OFFSETS_50 + RESIDUAL + BURN_IN + BOUNDED_RESIDUAL,
    "lead_residual_bounded_anchor": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + BOUNDED_RESIDUAL
    + ("residual_alpha:2.5",),
    # ... the best plain-actor and bounded-residual rows with 5-step returns
    "lead_bc_long_alpha05_nstep": LAST_DETECTION
    + OFFSETS_50
    + REWARD_NORM
    + LONG_CLONING
    + ("bc_alpha:0.5",)
    + N_STEP,
    "lead_residual_bounded_anchor_nstep": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + BOUNDED_RESIDUAL
    + ("residual_alpha:2.5",)
    + N_STEP,
    # ... the bound the same in cells per step for every agent (the helicopter's 0.2 is 25
    # cells a step in action units; review cause 5)
    "lead_residual_bounded_anchor_speed": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + BOUNDED_RESIDUAL
    + ("policy_kwargs.residual_per_agent:speed", "residual_alpha:2.5"),
    "lead_bc_long_alpha05_stable": LAST_DETECTION
    + OFFSETS_50
    + REWARD_NORM
    + LONG_CLONING
    + ("bc_alpha:0.5",)
    + STABLE_UPDATES,
    # ... trained on map 0 and maps 10-19 (Table 3's PMC-Heu-Bounded-Maps)
    "lead_residual_bounded_anchor_map_pool": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + BOUNDED_RESIDUAL
    + ("residual_alpha:2.5",)
    + MAP_POOL_WITH_0,
    "lead_residual_bounded_anchor_stable": LAST_DETECTION
    + OFFSETS_50
    + RESIDUAL
    + BURN_IN
    + BOUNDED_RESIDUAL
    + ("residual_alpha:2.5",)
    + STABLE_UPDATES,
}
DEFAULT_SEEDS = (11, 12, 13)
#: the residual actors' configs get a figure of their own (with "lead", what they build on)
RESIDUAL_CONFIGS = (
    "lead_residual",
    "lead_residual_burnin",
    "lead_residual_anchor",
    "lead_residual_anchor_map_pool",
    "lead_residual_warmup",
    "lead_residual_bounded",
    "lead_residual_bounded_anchor",
    "lead_residual_bounded_anchor_nstep",
    "lead_residual_bounded_anchor_stable",
    "lead_residual_bounded_anchor_speed",
    "lead_residual_bounded_anchor_map_pool",
)
#: beyond the paper (online filters, no filter, a distribution of maps) get a third figure,
#: with the baselines they are read against
#: plain actors cloned from the rule get a figure of their own (with what they compare with)
CLONED_CONFIGS = (
    "lead_bc_anchor",
    "lead_bc",
    "lead_bc_anchor_long",
    "lead_radial_bc_anchor_long",
    "lead_bc_anchor_long_privileged",
    "lead_bc_long_alpha05",
    "lead_bc_long_alpha05_nstep",
    "lead_bc_long_alpha05_stable",
)
CLONED_BASELINES = ("lead_reward_norm", "lead_residual_anchor")
BEYOND_CONFIGS = (
    "online_refine",
    "online_refine_rehearsal",
    "online_refine_slow",
    "online_refine_rehearsal_slow",
    "online_refine_rehearsal_gated",
    "online_refine_rehearsal_slow_gated",
    "online_refine_rehearsal_gated_large_batch",
    "online_scratch",
    "baseobs",
    "lead_reward_norm_map_pool",
    "lead_reward_norm_executed",
    "lead_reward_norm_privileged",
    "lead_radial_reward_norm",
)
BEYOND_BASELINES = ("default", "lead_reward_norm")


@dataclass(frozen=True)
class Run:
    """One training run of the ablation.

    :param config: a name of :data:`CONFIGS`.
    :param seed: training seed.
    :param steps: env steps.
    :param evals: validation evaluations over the run (every ``steps // evals`` env steps).
    :param eval_episodes: validation episodes per evaluation.
    """

    config: str
    seed: int
    steps: int
    evals: int
    eval_episodes: int

    @property
    def name(self) -> str:
        return f"{self.config}_s{self.seed}"

    @property
    def params(self) -> list[str]:
        overrides = list(CONFIGS[self.config])
        if BASE_OBS[0] in overrides:
            return overrides  # another observation variant: no filter to name
        return [f"{_FE}.filter_checkpoint:{FILTER}", *overrides]


def run_block(run: Run, conf: Path) -> dict[str, Any]:
    """The validated YAML block of ``run`` after its overrides (what defines it).

    :raises ValueError: an override the schema refuses.
    """
    from sb3_pmc.common.cli import parse_kwargs
    from sb3_pmc.zoo.config import apply_overrides, load_config_file, select_block, validate_hyperparams

    name = f"{ENV_ID}-{BLOCK}"
    block = apply_overrides(select_block(load_config_file(conf), name, conf), parse_kwargs(run.params))
    block["n_timesteps"] = run.steps
    return validate_hyperparams(block, f"{conf} [{name}] + {run.config}")


def run_key(run: Run, conf: Path) -> str:
    """sha256 over everything that defines ``run``'s result (not the code revision: the
    record names it; rerun with ``--rerun`` after a change that should count)."""
    return payload_key(
        {"block": run_block(run, conf), "seed": run.seed, "evals": run.evals, "episodes": run.eval_episodes}
    )


def plan(configs: list[str], seeds: list[int], steps: int, evals: int, eval_episodes: int) -> list[Run]:
    """Runs seed-major (every config of the first seed, then the next), so a partial
    ablation already compares every config.

    :raises ValueError: an unknown config name.
    """
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        raise ValueError(f"unknown config(s) {', '.join(unknown)}; configs: {', '.join(CONFIGS)}")
    return [Run(c, s, steps, evals, eval_episodes) for s in seeds for c in configs]


def train_command(run: Run, work: Path, conf: Path) -> list[str]:
    """The ``python -m sb3_pmc.train`` command line of ``run``."""
    interval = max(1, run.steps // run.evals)
    return [
        sys.executable, "-m", "sb3_pmc.train", "--algo", "maddpg", "--env", ENV_ID, "--variant", BLOCK,
        "-conf", str(conf), "--seed", str(run.seed), "-n", str(run.steps), "-f", str(run_folder(work, run)),
        "-tb", str(work / "tensorboard" / run.name), "--eval-freq", str(interval),
        "--eval-episodes", str(run.eval_episodes), "--save-freq", str(interval), "--num-threads", "1",
        "--no-progress", "--verbose", "0", "-params", *run.params,
    ]  # fmt: skip


def run_folder(work: Path, run: Run) -> Path:
    return work / "logs" / run.name


def run_dir_of(work: Path, run: Run) -> Path | None:
    """The newest run folder of ``run`` (``None`` before the first)."""
    from sb3_pmc.zoo.experiment import get_latest_run_id

    log_path = run_folder(work, run) / "maddpg"
    name = f"{ENV_ID}-{BLOCK}"
    run_id = get_latest_run_id(log_path, name)
    return log_path / f"{name}_{run_id}" if run_id else None


def train_one(run: Run, work: Path, conf: Path, key: str) -> dict[str, Any]:
    """Train (or resume) ``run`` and return its record."""
    name = f"{ENV_ID}-{BLOCK}"
    cmd = train_command(run, work, conf)
    existing = run_dir_of(work, run)
    finished = existing is not None and (existing / f"{name}.zip").is_file()
    if finished and _same_run(existing / name, run):
        # finished, but its record was never written (the command was stopped meanwhile)
        return _record(run, key, existing, cmd, wall=None)
    if finished:
        existing = None  # a finished run of other settings: train a fresh one beside it
    elif existing is not None and any(existing.glob("rl_model_*_steps.zip")):
        cmd = [*cmd, "--resume"]
    wall = run_logged(cmd, work / "logs" / f"{run.name}.log", f"run {run.name}")
    return _record(run, key, run_dir_of(work, run), cmd, wall)


def _same_run(config_dir: Path, run: Run) -> bool:
    """Whether the run whose ``args.yml`` is in ``config_dir`` is ``run`` (seed, steps,
    overrides and evaluation settings)."""
    import yaml

    from sb3_pmc.common.cli import parse_kwargs

    try:
        saved = yaml.safe_load((config_dir / "args.yml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return False
    return (
        saved.get("seed") == run.seed
        and saved.get("n_timesteps") == run.steps
        and saved.get("eval_freq") == max(1, run.steps // run.evals)
        and saved.get("eval_episodes") == run.eval_episodes
        and saved.get("hyperparams") == parse_kwargs(run.params)
    )


def _run_wall_s(run_dir: Path) -> float:
    """A finished run's wall time from its files: its command line written at the start,
    its final model at the end."""
    name = f"{ENV_ID}-{BLOCK}"
    return (run_dir / f"{name}.zip").stat().st_mtime - (run_dir / name / "command.txt").stat().st_mtime


def _record(run: Run, key: str, run_dir: Path, cmd: list[str], wall: float | None) -> dict[str, Any]:
    curve = validation_curve(run_dir)
    if wall is None:  # recovered from the run folder: its own timing
        wall = _run_wall_s(run_dir)
    return {
        "key": key,
        "config": run.config,
        "seed": run.seed,
        "params": list(CONFIGS[run.config]),
        "filter": dict(p.split(":", 1) for p in run.params).get(f"{_FE}.filter_checkpoint"),  # None: BaseObs
        "env_steps": run.steps,
        "evals": run.evals,
        "eval_episodes": run.eval_episodes,
        "wall_s_this_session": wall,
        "resumed": "--resume" in cmd,
        "curve": curve,
        "final_detection_rate": curve["detection_rate"][-1],
        "best_detection_rate": max(curve["detection_rate"]),
        "best_at_env_steps": curve["env_steps"][int(np.argmax(curve["detection_rate"]))],
        "final_team_reward": curve["team_reward"][-1],
        "provenance": provenance(" ".join(cmd)),
    }


def run_all(
    runs: list[Run], work: Path, conf: Path, records: Path, jobs: int, time_limit_s: float | None, rerun: bool
) -> dict[str, list[str]]:
    """Train every run without a matching record, ``jobs`` at a time.

    :return: ``{"reused", "trained", "left"}`` run names.
    """
    from tqdm import tqdm

    todo, reused = [], []
    for run in runs:
        key = run_key(run, conf)
        if not rerun and read_record(records / f"{run.name}.json", key) is not None:
            reused.append(run.name)
        else:
            todo.append((run, key))
    t0 = time.monotonic()
    trained: list[str] = []
    left: list[str] = []

    def job(item: tuple[Run, str]) -> str:
        run, key = item
        if time_limit_s is not None and time.monotonic() - t0 > time_limit_s:
            left.append(run.name)
            return run.name
        write_record(records / f"{run.name}.json", train_one(run, work, conf, key))
        trained.append(run.name)
        return run.name

    with (
        ThreadPoolExecutor(max_workers=jobs) as pool,
        tqdm(total=len(todo), desc="training runs", unit="run") as bar,
    ):
        for name in pool.map(job, todo):
            bar.set_postfix_str(name)
            bar.update(1)
    return {"reused": reused, "trained": trained, "left": left}


def team_reference(records: Path, eval_episodes: int, spec: str, name: str, key_text: str) -> dict[str, Any]:
    """A scripted team's mean detection rate on the ablation's validation episodes, from its
    record ``<records>/<name>.json`` (evaluated once, reused while ``key_text`` is the same).

    :param spec: the team (an evaluate team spec).
    :param key_text: what defines the record (hashed into its key).
    """
    from sb3_pmc.evaluation.evaluation import evaluate_teams
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    key = text_key(key_text)
    path = records / f"{name}.json"
    record = read_record(path, key)
    if record is None:
        row = evaluate_teams([spec], eval_episodes, VALIDATION_SEED, progress=False)[0]
        record = {
            "key": key,
            "team": row["team"],
            "seed": VALIDATION_SEED,
            "episodes": eval_episodes,
            "detection_rate": row["summary"]["detection_rate_mean"],
            "team_reward": row["summary"]["reward_mean"],
            "provenance": provenance(),
        }
        write_record(path, record)
    return record


def heuristic_reference(records: Path, eval_episodes: int) -> dict[str, Any]:
    """The heuristic team's mean detection rate on the same validation episodes (its record
    ``<records>/heuristic_validation.json``, evaluated once and reused)."""
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    key_text = f"heuristic {VALIDATION_SEED} {eval_episodes}"
    return team_reference(records, eval_episodes, "heuristic", "heuristic_validation", key_text)


def rule_reference(records: Path, eval_episodes: int) -> dict[str, Any]:
    """The PMC(Heu)+Highest-Prob rule's mean detection rate on the same validation episodes,
    with the ablation's filter (its record ``<records>/rule_validation.json``, keyed by the
    filter's sha256, evaluated once and reused): what the cloned and residual actors start from."""
    from sb3_pmc.zoo.callbacks import VALIDATION_SEED

    spec = f"highest-prob:{FILTER}"
    key_text = f"{spec} {file_sha256(FILTER)} {VALIDATION_SEED} {eval_episodes}"
    return team_reference(records, eval_episodes, spec, "rule_validation", key_text)


# ---------------------------------------------------------------------------- tables
def load_records(records: Path, runs: list[Run], conf: Path) -> dict[str, list[dict[str, Any]]]:
    """Matching records per config, in plan order (configs without any left out)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        record = read_record(records / f"{run.name}.json", run_key(run, conf))
        if record is not None:
            out.setdefault(run.config, []).append(record)
    return out


def summarise(by_config: dict[str, list[dict[str, Any]]], n_seeds: int) -> list[dict[str, Any]]:
    """One row per config: mean and std over seeds of the final / best validation detection
    rate and final team reward, and the median wall time per run."""
    rows = []
    for config, recs in by_config.items():
        row: dict[str, Any] = {"config": config, "seeds": len(recs), "of_seeds": n_seeds}
        for metric in ("final_detection_rate", "best_detection_rate", "final_team_reward"):
            values = [r[metric] for r in recs]
            row[f"{metric}_mean"], row[f"{metric}_std"] = float(np.mean(values)), float(np.std(values))
        row["median_wall_min"] = float(np.median([r["wall_s_this_session"] for r in recs]) / 60)
        row["changes"] = " ".join(CONFIGS[config]) or "(the YAML default)"
        rows.append(row)
    return rows


#: the table's columns
COLUMNS = (
    "config",
    "seeds",
    "final detection",
    "best detection",
    "final team reward",
    "wall min/run",
    "changes",
)


def write_outputs(
    by_config: dict[str, list[dict[str, Any]]],
    runs: list[Run],
    out: Path,
    heuristic: dict[str, Any],
    rule: dict[str, Any] | None = None,
) -> list[Path]:
    """``learning_ablation.{md,csv,json}`` and ``figures/learning_ablation.png``.

    :param heuristic: the heuristic's validation record (:func:`heuristic_reference`).
    :param rule: the Highest-Prob rule's (:func:`rule_reference`), a second reference.
    """
    from sb3_pmc.paper.figures import learning_curves_figure

    n_seeds = len({r.seed for r in runs})
    steps = runs[0].steps
    rows = summarise(by_config, n_seeds)
    prov = provenance()
    lines = [
        *_intro_lines(runs, prov, heuristic, rule),
        *markdown_table(COLUMNS, (_table_cells(row, by_config[row["config"]], n_seeds) for row in rows)),
    ]
    if any(row["seeds"] < n_seeds for row in rows):
        lines += [
            "",
            "Rows with fewer seeds than planned are unfinished; rerun the command to complete them.",
        ]
    paths = write_table_files(
        out, "learning_ablation", "\n".join(lines) + "\n", rows, {"heuristic": heuristic, "rows": rows}, prov
    )
    curves = {c: [r["curve"] for r in recs] for c, recs in by_config.items()}
    reference = {f"Heuristic ({heuristic['episodes']} validation episodes)": heuristic["detection_rate"]}
    if rule:
        reference[f"{rule['team']} ({rule['episodes']} validation episodes)"] = rule["detection_rate"]
    for name, (what, configs) in figure_groups(list(curves)).items():
        if configs:
            paths.append(
                learning_curves_figure(
                    {c: curves[c] for c in configs},
                    out / "figures" / name,
                    title=f"{what}: validation detection rate ({steps:,} env steps)",
                    reference=reference,
                )
            )
    return paths


def _intro_lines(
    runs: list[Run], prov: dict, heuristic: dict[str, Any], rule: dict[str, Any] | None
) -> list[str]:
    """The title, where the table came from, and what it measures against which references."""
    return [
        f"# Learning ablation: PMC(Heu)+MADDPG at {runs[0].steps:,} env steps",
        "",
        produced_by(prov),
        "",
        f"Validation detection rate (mean +- std over training seeds; {runs[0].eval_episodes} validation "
        f"episodes per evaluation, {runs[0].evals} evaluations per run; never Table 3's evaluation seeds). "
        "'final' is the last evaluation, 'best' the best one of the run. The heuristic team detects "
        f"{heuristic['detection_rate']:.3f} of the time on the same validation episodes"
        + (
            f", the scripted {rule['team']} rule (what the cloned and residual actors start from) "
            f"{rule['detection_rate']:.3f}."
            if rule
            else "."
        ),
        "",
    ]


def _table_cells(row: dict[str, Any], recs: list[dict[str, Any]], n_seeds: int) -> list[str]:
    """One table row: the config, its seeds, the three metrics over seeds, wall time, changes."""
    return [
        row["config"],
        f"{row['seeds']} of {n_seeds}",
        *(
            mean_std([r[m] for r in recs], 3, sep=" +- ")
            for m in ("final_detection_rate", "best_detection_rate", "final_team_reward")
        ),
        f"{row['median_wall_min']:.1f}",
        f"`{row['changes']}`",
    ]


def figure_groups(configs: list[str]) -> dict[str, tuple[str, list[str]]]:
    """The figures' files -> (what they show, the configs of ``configs`` they draw)."""
    residual = [c for c in RESIDUAL_CONFIGS if c in configs]
    beyond = [c for c in BEYOND_CONFIGS if c in configs]
    groups = {
        "learning_ablation.png": (
            "PMC(Heu)+MADDPG",
            [c for c in configs if c not in (*RESIDUAL_CONFIGS, *BEYOND_CONFIGS, *CLONED_CONFIGS)],
        )
    }
    cloned = [c for c in CLONED_CONFIGS if c in configs]
    if cloned:
        with_base = [c for c in (*CLONED_BASELINES, *cloned) if c in configs]
        groups["learning_ablation_cloned.png"] = ("Plain actors cloned from the rule", with_base)
    if residual:
        both = [c for c in ("lead", *residual) if c in configs]
        groups["learning_ablation_residual.png"] = ("Residual actors", both)
    if beyond:
        with_base = [c for c in (*BEYOND_BASELINES, *beyond) if c in configs]
        groups["learning_ablation_beyond.png"] = (
            "Online filters, no filter, ten maps, executed actions, privileged critics, radial offsets",
            with_base,
        )
    return groups
