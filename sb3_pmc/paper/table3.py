"""The paper's Table 3 from scratch: ``python -m sb3_pmc.reproduce [--budget B]``.

Stages (each one's wall time goes into the results):

1. **filters** — the random and heuristic datasets (collected if absent) and the FC and
   PMC filters fitted on each (:func:`sb3_pmc.paper.filter_tables.build_tables`, models
   ``fc, pmc``; their Tables 1/2 go to ``<work>/filter_tables``);
2. **training** — every learning row of Table 3 (the ``zoo_configs/maddpg.yml`` blocks
   BaseObs, Detections, FC-Random, FC-Heu, PMC-Random, PMC-Heu, and ours with departures
   from the paper: PMC-Heu-Lead, -Lead-RewardNorm, -Residual) for every training seed, as
   ``python -m sb3_pmc.train`` subprocesses, ``--jobs`` at a time, one torch thread each;
   runs land in ``<work>/logs/seed_<s>/maddpg/<block>_<n>/``. Each run's model
   (``best_model.zip``: the best mean team reward on the *validation* seeds during
   training, never on the test seeds) is evaluated on the ``--episodes`` test episodes as soon as it is trained and
   a record of it is written (``--records``, :mod:`sb3_pmc.paper.table3_records`): a run with a
   matching record is neither trained nor evaluated again, a finished run without one is
   recorded, an interrupted one resumed from its last checkpoint, so the command can be
   stopped, its records committed, and finished later on another machine;
3. **evaluation** — the scripted rows with :mod:`sb3_pmc.evaluate` on the same test
   episodes (seeds 100000 + i): Heuristic, EED, PMC(Heu)+Highest-Prob, PMC(Heu)+Search;
   a learning row pools its seeds' episodes from their records (mean +- std over all
   episodes) and also reports the spread of the per-seed means (mean +- std over seeds);
   last, the reference row (:data:`REFERENCE_ROWS`): the oracle, told the evader's true
   position, so not observation-only and no search team (left out of the claim check), the
   headroom over PMC(Heu)+Highest-Prob;
4. **figures** — training curves, the metric bars, side-by-side replays (Heuristic vs
   PMC(Heu)+MADDPG, same seed, the PMC Gaussians drawn) as GIF and three-frame strip;
5. **pretrained** (``--ship DIR`` only) — the PMC(Heu) filter and the PMC(Heu)+MADDPG models
   (or another row's, ``--ship-variant``) copied into ``DIR`` with a model card that records every shipped file's sha256 (checked by
   :mod:`sb3_pmc.maddpg.safe_load` before loading; ``--rehash-shipped DIR`` re-records them in an
   existing folder and rewrites its ``MODEL_CARD.md``, running nothing else).

``--budget`` scales every stage: dataset episodes, filter epochs, training env steps (and
``learning_starts``, evaluation and checkpoint intervals with them) and evaluation
episodes; ``--budget 1`` is the published-size datasets, the YAML's training length and 50
evaluation episodes. ``--filter-budget`` scales the filter stage alone (the committed table:
filters at 1, training at 0.2). With ``--storage URL`` the runs of stage 2 are a queue of
Optuna trials that any number of workers, on any machines, drain with the same command
(:mod:`sb3_pmc.paper.table3_queue`). Outputs: ``<out>/table3.{md,csv,json}`` and ``<out>/figures/``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.provenance import comment_header, provenance, write_json, write_text
from sb3_pmc.common.report import markdown_table, pm, provenance_lines
from sb3_pmc.evaluation.evaluation import (
    EVAL_SEED,
    evaluate_policy_episodes,
    evaluate_teams,
    reference_lines,
    resolve_team,
    summarise,
)
from sb3_pmc.paper import table3_runs
from sb3_pmc.paper.numbers import TABLE3
from sb3_pmc.paper.table3_runs import (  # noqa: F401  (importable from here, as before)
    ENV_ID,
    LEARNING_ROWS,
    TrainingJob,
    model_path,
    run_block,
    run_dir_of,
    train_command,
)

SCRIPTED_ROWS: tuple[str, ...] = ("heuristic", "eed", "highest-prob:{pmc}", "filter-search:{pmc}")
#: reference rows under the others, not observation-only: the oracle told the evader's position
REFERENCE_ROWS: tuple[str, ...] = ("oracle",)
DEFAULT_SEEDS = (1000, 2000, 3000)
METRICS = ("detection_rate", "closest_distance", "reward")
SHIPPED_NAME = ENV_ID  # pretrained/<env>.zip: what enjoy -f pretrained/ finds
#: episodes of the model card's quick check (the test suite replays them)
CARD_CHECK_EPISODES = 5


def _scaled(value: float, budget: float, minimum: int) -> int:
    return max(minimum, round(value * budget))


def _block_steps(conf: Path, variant: str) -> tuple[int, int, int]:
    """``n_timesteps``, ``learning_starts`` and ``actor_learning_starts`` of a maddpg.yml
    block (env steps; the budget scales all three)."""
    from sb3_pmc.zoo.config import load_config_file, select_block, validate_hyperparams

    block = validate_hyperparams(select_block(load_config_file(conf), f"{ENV_ID}-{variant}", conf))
    return (
        int(block["n_timesteps"]),
        int(block.get("learning_starts", 100)),
        int(block.get("actor_learning_starts", 0)),
    )


# ---------------------------------------------------------------------------- stage 1
def stage_filters(
    work: Path,
    budget: float,
    reuse: bool,
    progress: bool,
    variants: list[str] | None = None,
    filter_budget: float | None = None,
) -> dict[str, Any]:
    """Fit FC and PMC on both datasets, or with ``reuse`` keep the checkpoints in
    ``<work>/filters/*.pt`` and fit only the missing ones (of those the rows of ``variants``
    read, and ``pmc_heuristic.pt``, which the scripted filter-guided rows read; default every
    row). Keeping a present checkpoint matters: the learning rows' records are keyed by its
    sha256, so refitting it would invalidate every finished run that read it.

    :param filter_budget: scales the datasets and the fits' epochs (default ``budget``): the
        filters can be fitted at the published size while the training runs are short.
    """
    from sb3_pmc.paper.filter_tables import build_tables

    fb = budget if filter_budget is None else filter_budget
    needed = {"pmc_heuristic"} | {
        stem for variant, _, stem in LEARNING_ROWS if stem and (variants is None or variant in variants)
    }
    ckpts = {stem: work / "filters" / f"{stem}.pt" for stem in sorted(needed)}
    missing = sorted(ckpts)
    if reuse:
        from sb3_pmc.filters import load_filter

        # refuses a corrupt file or another observation layout; a checkpoint of another
        # architecture than its name says (an old-format PMC now loads as pmc_v1) is refitted
        missing = [
            stem
            for stem, p in ckpts.items()
            if not (p.is_file() and load_filter(p).arch == stem.split("_")[0])
        ]
        if not missing:
            return {"reused": sorted(str(p) for p in ckpts.values())}
    # without reuse: FC and PMC on both datasets in one call (its Tables 1/2 and dt split cover
    # both); with it: only the missing checkpoints, one call per dataset
    fits: dict[tuple[str, ...], set[str]] = {("random", "heuristic"): {"fc", "pmc"}}
    if reuse:
        fits = {}
        for stem in missing:
            arch, dataset = stem.split("_", 1)
            fits.setdefault((dataset,), set()).add(arch)
    timings: dict[str, float] = {}
    for datasets in sorted(fits):
        results = build_tables(
            data_dir=work,
            ckpt_dir=work / "filters",
            out_dir=work / "filter_tables",
            policies=datasets,
            models=tuple(sorted(fits[datasets])),
            budget=fb,
            train_episodes=_scaled(300, fb, 4),
            test_episodes=_scaled(100, fb, 2),
            seeds=(0,),
            seq_seeds=0,
            ablation_policies=(),
            records_dir=work / "filter_fits",
            progress=progress,
        )
        for k, v in results["timings_s"].items():  # fits_s summed over the calls
            timings[k] = timings.get(k, 0.0) + v
    out: dict[str, Any] = {"timings_s": timings, "checkpoints": sorted(str(p) for p in ckpts.values())}
    if reuse:
        out["reused"] = sorted(str(ckpts[s]) for s in ckpts if s not in missing)
        out["fitted"] = sorted(str(ckpts[s]) for s in missing)
    return out


# ---------------------------------------------------------------------------- stage 2
def plan_training(
    work: Path,
    budget: float,
    seeds: list[int],
    conf: Path,
    variants: list[str],
    n_episodes: int,
    env_kwargs: dict[str, Any] | None = None,
) -> list[TrainingJob]:
    """Every (variant, seed) run of Table 3 at ``budget``: its command, log and record key.

    :param env_kwargs: the env of Table 3's episodes (default: the paper's game); every
        variant's block must train on an env whose observations mean the same.
    :raises ValueError: a block trained on another env than ``env_kwargs``.
    """
    from sb3_pmc.paper import table3_records

    env_kwargs = dict(env_kwargs or {})
    todo = []
    for variant, _, filt in LEARNING_ROWS:
        if variant not in variants:
            continue
        steps, starts, actor_starts = _block_steps(conf, variant)
        n_steps = _scaled(steps, budget, 400)
        learning_starts = min(_scaled(starts, budget, 100), n_steps // 2)
        actor_learning_starts = round(actor_starts * budget)
        filt_path = work / "filters" / f"{filt}.pt" if filt else None
        resolved = run_block(conf, variant, n_steps, learning_starts, filt_path, actor_learning_starts)
        _check_block_env(variant, resolved.get("env_kwargs") or {}, env_kwargs)
        block = table3_records.block_for_key(resolved)
        for seed in seeds:
            cmd = train_command(
                variant, seed, work, n_steps, learning_starts, conf, filt, actor_learning_starts
            )
            log = work / "logs" / f"seed_{seed}" / f"{variant}.log"
            key = table3_records.run_key(block, seed, n_episodes, EVAL_SEED)
            todo.append(TrainingJob(variant, seed, cmd, work, log, n_steps, key, env_kwargs))
    return todo


def _env_mismatches(block_env: dict[str, Any], env_kwargs: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """What differs between a block's env and a table's in what an observation means."""
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.common.env_match import env_mismatches, plain_env_kwargs

    trained = plain_env_kwargs(FugitiveConfig.from_kwargs(**block_env))
    return env_mismatches(trained, plain_env_kwargs(FugitiveConfig.from_kwargs(**env_kwargs)))


def _plays(conf: Path, variant: str, env_kwargs: dict[str, Any]) -> bool:
    """Whether ``variant``'s block trains on the env of a table of ``env_kwargs`` (a block
    missing from ``conf`` is left to the stages, which name it)."""
    from sb3_pmc.zoo.config import load_config_file, select_block

    try:
        block = select_block(load_config_file(conf), f"{ENV_ID}-{variant}", conf)
    except (KeyError, ValueError, OSError):
        return True
    return not _env_mismatches(dict(block.get("env_kwargs") or {}), env_kwargs)


def _check_block_env(variant: str, block_env: dict[str, Any], env_kwargs: dict[str, Any]) -> None:
    """Refuse a variant whose block trains on an env whose observations mean something else
    than Table 3's (``env_kwargs``): its models could not play Table 3's episodes."""
    diffs = _env_mismatches(block_env, env_kwargs)
    if diffs:
        what = ", ".join(f"{k}: the block {a!r}, the table {b!r}" for k, a, b in diffs)
        raise ValueError(
            f"variant {variant!r} trains on another env than this table's ({what}); "
            f"give --env-kwargs as its block's env_kwargs, or choose variants of this env"
        )


def stage_training(
    work: Path,
    budget: float,
    seeds: list[int],
    jobs: int,
    conf: Path,
    variants: list[str],
    progress: bool,
    records: Path,
    n_episodes: int,
    env_kwargs: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Train and evaluate every (variant, seed), ``jobs`` at a time; return one record per run
    (see :mod:`sb3_pmc.paper.table3_records`: a run with a matching record in ``records`` is
    neither trained nor evaluated again)."""
    from tqdm import tqdm

    todo = plan_training(work, budget, seeds, conf, variants, n_episodes, env_kwargs)
    out = []
    with (
        ThreadPoolExecutor(max_workers=jobs) as pool,
        tqdm(total=len(todo), desc="training runs", unit="run", disable=not progress) as bar,
    ):
        for record in pool.map(lambda job: table3_runs.run_one(job, records, n_episodes), todo):
            out.append(record)
            bar.update(1)
    return out


def run_summary(record: dict[str, Any]) -> dict[str, Any]:
    """What ``table3.json`` says of one run (its record without the per-episode data)."""
    keep = (
        "variant",
        "seed",
        "env_steps",
        "evaluated_env_steps",
        "run",
        "evaluated_model",
        "wall_s",
        "from_record",
    )
    return {k: record.get(k) for k in keep} | {"git_revision": record["provenance"].get("git_revision")}


# ---------------------------------------------------------------------------- stage 3
def pooled_row(label: str, per_seed: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    """A learning row: every seed's episodes pooled, plus mean +- std of the per-seed means."""
    episodes = [e for eps in per_seed.values() for e in eps]
    summary = summarise(episodes)
    seed_means = {s: summarise(eps) for s, eps in per_seed.items()}
    for m in METRICS:
        means = np.array([seed_means[s][f"{m}_mean"] for s in per_seed])
        summary[f"seed_{m}_mean"] = float(means.mean())
        summary[f"seed_{m}_std"] = float(means.std())
    summary["seeds"] = len(per_seed)
    return {
        "team": label,
        "summary": summary,
        "per_seed": {str(s): seed_means[s] for s in per_seed},
        "episodes": episodes,
    }


def stage_evaluation(
    work: Path,
    runs: list[dict[str, Any]],
    n_episodes: int,
    progress: bool,
    env_kwargs: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Every Table 3 row on the same ``n_episodes`` evaluation episodes: the scripted teams
    evaluated here, the learning rows from their runs' records (evaluated in stage 2), then
    the reference rows (:data:`REFERENCE_ROWS`, marked ``"reference"``); ``env_kwargs``: the
    env of those episodes (default the paper's game; with several evaders the scripted teams
    split their searchers, :mod:`sb3_pmc.teams.split`)."""
    pmc = work / "filters" / "pmc_heuristic.pt"
    env = env_kwargs or None
    rows = evaluate_teams(
        [s.format(pmc=pmc) for s in SCRIPTED_ROWS], n_episodes, env_kwargs=env, progress=progress
    )
    for variant, label, _ in LEARNING_ROWS:
        mine = sorted((r for r in runs if r["variant"] == variant), key=lambda r: r["seed"])
        if mine:
            rows.append(pooled_row(label, {r["seed"]: r["episodes"] for r in mine}))
    return rows + evaluate_teams(list(REFERENCE_ROWS), n_episodes, env_kwargs=env, progress=progress)


# ---------------------------------------------------------------------------- stage 4
def stage_figures(
    work: Path,
    out: Path,
    runs: list[dict[str, Any]],
    rows: list[dict[str, Any]],
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, str]:
    """Training curves, metric bars and the side-by-side replay (the paper's game only);
    returns the files."""
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.paper import figures
    from sb3_pmc.teams import make_team

    fig_dir = out / "figures"
    curves = {}
    for variant, label, _ in LEARNING_ROWS:
        mine = [r["training_curve"] for r in runs if r["variant"] == variant]
        if mine:
            curves[label] = mine
    written = {}
    if curves:
        written["training_curves"] = str(figures.training_curves(curves, fig_dir / "training_curves.png"))
    paper = None if env_kwargs else TABLE3  # the paper's numbers are of its game
    written["metric_bars"] = str(figures.metric_bars(rows, fig_dir / "table3_bars.png", paper=paper))
    # the replay needs a model on this machine (a run recorded elsewhere has none here)
    pmc_runs = [r for r in runs if r["variant"] == "PMC-Heu" and Path(r["evaluated_model"]).is_file()]
    pmc_runs = [] if env_kwargs else pmc_runs
    if pmc_runs:
        config = FugitiveConfig.from_kwargs()
        _, model = resolve_team(pmc_runs[0]["evaluated_model"], config, 0)
        gif, strip = figures.side_by_side_replay(
            [("Heuristic", make_team("heuristic", config, seed=0)), ("PMC(Heu)+MADDPG", model)],
            EVAL_SEED,
            fig_dir / "replay_heuristic_vs_pmc_maddpg.gif",
            fig_dir / "replay_heuristic_vs_pmc_maddpg_strip.png",
            filter_checkpoint=work / "filters" / "pmc_heuristic.pt",
        )
        written["replay_gif"], written["replay_strip"] = str(gif), str(strip)
    return written


# ---------------------------------------------------------------------------- stage 5
def stage_pretrained(
    ship: Path,
    work: Path,
    runs: list[dict[str, Any]],
    rows: list[dict[str, Any]],
    prov: dict,
    budget: float,
    variant: str = "PMC-Heu",
    env_kwargs: dict[str, Any] | None = None,
) -> list[str]:
    """Copy the PMC(Heu) filter and the models of the ``variant`` row (default
    PMC(Heu)+MADDPG) into ``ship`` with a model card (which records the sha256 of every
    shipped file; ``env_kwargs``: the env they play, default the paper's game)."""
    from sb3_pmc.maddpg.safe_load import load_maddpg
    from sb3_pmc.zoo.callbacks import atomic_save_model

    label = next((lab for v, lab, _ in LEARNING_ROWS if v == variant), None)
    if label is None:
        raise ValueError(
            f"--ship-variant {variant!r} is not a learning row; choose from {[v for v, _, _ in LEARNING_ROWS]}"
        )
    pmc_runs = sorted((r for r in runs if r["variant"] == variant), key=lambda r: r["seed"])
    if not pmc_runs:
        raise ValueError(f"--ship needs the {variant} variant trained")
    absent = [r["evaluated_model"] for r in pmc_runs if not Path(r["evaluated_model"]).is_file()]
    if absent:  # a record from another machine carries no model
        raise ValueError(f"--ship needs the models on this machine; absent: {', '.join(absent)}")
    ship.mkdir(parents=True, exist_ok=True)
    written = []

    def copy(src: Path, dst: Path) -> None:
        tmp = dst.with_name(f".{dst.name}.tmp")
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)  # atomic: a reader never sees half a model
        written.append(str(dst))

    copy(work / "filters" / "pmc_heuristic.pt", ship / "pmc_heuristic.pt")
    seeds = {}
    row = next(x for x in rows if x["team"] == label)
    for i, r in enumerate(pmc_runs):
        src = Path(r["evaluated_model"])
        # the first seed is <env>.zip, what enjoy -f pretrained/ and the demo load
        name = f"{SHIPPED_NAME}.zip" if i == 0 else f"{SHIPPED_NAME}_seed{r['seed']}.zip"
        model = slim_model(src)
        atomic_save_model(model, ship / name)
        written.append(str(ship / name))
        if i == 0:
            config = Path(r["run"]) / f"{ENV_ID}-{variant}" / "config.yml"
            if config.is_file():
                (ship / SHIPPED_NAME).mkdir(exist_ok=True)
                copy(config, ship / SHIPPED_NAME / "config.yml")
        # what a user loads, checked as such (the hashes are recorded below, once all are written)
        model = load_maddpg(ship / name, device="cpu", verify=False)
        quick = summarise(
            evaluate_policy_episodes(
                model, CARD_CHECK_EPISODES, EVAL_SEED, env_kwargs or None, progress=False
            )
        )
        seeds[name] = {
            "training_seed": r["seed"],
            "env_steps": int(model.num_timesteps // model.n_agents),
            "source": str(src),
            "evaluation": row["per_seed"][str(r["seed"])],
            f"first_{CARD_CHECK_EPISODES}_episodes": quick,
        }
    card = {
        "provenance": prov,
        "budget": budget,
        "config_block": f"{ENV_ID}-{variant} (zoo_configs/maddpg.yml)",
        "variant": variant,
        "folder": str(ship),
        "filter": "pmc_heuristic.pt",
        "default_model": f"{SHIPPED_NAME}.zip",
        "evaluation_first_seed": EVAL_SEED,
        "models": seeds,
        "row": {k: v for k, v in row.items() if k != "episodes"},
    }
    if env_kwargs:
        card["env_kwargs"] = dict(env_kwargs)
    return written + write_card(ship, card)


def shipped_files(card: dict[str, Any]) -> list[str]:
    """The files of a shipped folder that its card records a sha256 of: the filter, the
    filter the agents were trained with when that is another file, and the models."""
    agents = card.get("agents_filter")
    return [card["filter"], *([agents] if agents and agents != card["filter"] else []), *card["models"]]


#: where ``--ship-filter`` keeps the filter the shipped agents were trained with
AGENTS_FILTER_NAME = "pmc_heuristic_agents.pt"


def ship_filter(checkpoint: str | Path, ship: str | Path) -> list[str]:
    """Replace the shipped filter of ``ship`` by ``checkpoint`` (``--ship-filter CKPT --ship
    DIR``), keeping the agents' own filter beside it.

    The shipped agents carry the weights of the filter they were trained with inside their
    zips; the first time the filter is replaced, that file is kept as
    :data:`AGENTS_FILTER_NAME` (``card["agents_filter"]``), so the card still names what the
    agents read. The card records the new filter's fit and the command, and every hash.

    :raises FileNotFoundError: no card in ``ship`` or no checkpoint.
    :raises ValueError: a checkpoint of an unfinished fit, of another layout or corrupt.
    """
    from sb3_pmc.filters import load_filter

    ship, checkpoint = Path(ship), Path(checkpoint)
    path = ship / "model_card.json"
    if not path.is_file():
        raise FileNotFoundError(f"no model card {path} (python -m sb3_pmc.reproduce --ship {ship} makes one)")
    card = json.loads(path.read_text())
    old = ship / card["filter"]
    new = load_filter(checkpoint, expected_layout=load_filter(old).layout)  # refuses an unfinished fit
    if not card.get("agents_filter"):
        os.replace(old, ship / AGENTS_FILTER_NAME)
        card["agents_filter"] = AGENTS_FILTER_NAME
    tmp = ship / f".{card['filter']}.tmp"
    shutil.copyfile(checkpoint, tmp)
    os.replace(tmp, ship / card["filter"])
    training = new.training_metadata
    card["filter_refit"] = {
        "provenance": provenance(),
        "source": str(checkpoint),
        "arch": new.arch,
        "hparams": dict(new.hparams),
        "epochs_run": training.get("epochs_run"),
        "best_epoch": training.get("best_epoch"),
        "best_val_nll": training.get("best_val_nll"),
        "dataset": {k: new.dataset_metadata.get(k) for k in ("policy", "n_episodes", "data_sha256")},
    }
    card["sha256_provenance"] = provenance()
    return [str(ship / card["filter"]), *write_card(ship, card)]


def write_card(ship: Path, card: dict[str, Any]) -> list[str]:
    """Record the sha256 of every shipped file in ``card`` and write ``model_card.json`` and
    ``MODEL_CARD.md`` into ``ship`` (atomically); returns their paths."""
    from sb3_pmc.maddpg.safe_load import record_hashes

    card["sha256"] = record_hashes(ship, shipped_files(card))
    return [
        str(write_json(ship / "model_card.json", card)),
        str(write_text(ship / "MODEL_CARD.md", model_card_markdown(card))),
    ]


def rehash_shipped(ship: str | Path) -> list[str]:
    """Re-record the sha256 of the files of an existing shipped folder in its
    ``model_card.json`` and rewrite its ``MODEL_CARD.md`` (``--rehash-shipped DIR``); the
    rest of the card is kept, and the command that recorded the hashes goes into
    ``card["sha256_provenance"]``.

    :raises FileNotFoundError: no model card, or a file it lists is absent.
    :raises ValueError: the card is not a shipped folder's card.
    """
    ship = Path(ship)
    path = ship / "model_card.json"
    if not path.is_file():
        raise FileNotFoundError(f"no model card {path} (python -m sb3_pmc.reproduce --ship {ship} makes one)")
    try:
        card = json.loads(path.read_text())
        shipped_files(card)
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(
            f"{path} is not a shipped folder's model card ({type(err).__name__}: {err})"
        ) from None
    card["sha256_provenance"] = provenance()
    return write_card(ship, card)


def slim_model(path: Path):
    """The model at ``path`` without its optimisers' running averages (half the zip): the
    shipped models act exactly as trained; training them further restarts Adam's moments.
    Loaded with :func:`sb3_pmc.maddpg.safe_load.load_maddpg`, so the shipped zip holds only the
    loader's safe rebuilds of the pickled fields."""
    from sb3_pmc.maddpg.safe_load import load_maddpg

    model = load_maddpg(path, device="cpu")
    for opt in (model.actor.optimizer, model.critic.optimizer):
        opt.state.clear()
    return model


def model_card_markdown(card: dict[str, Any]) -> str:
    """The human-readable model card."""
    team = card["row"].get("team", "PMC(Heu)+MADDPG")
    variant, folder = card.get("variant", "PMC-Heu"), card.get("folder", "pretrained")
    lines = [
        f"# Pretrained {team} for FugitiveEscape-v0{_env_title(card.get('env_kwargs'))}",
        "",
        "MADDPG (`sb3_pmc.MADDPG`, a TD3 subclass with a centralised critic per searcher) whose",
        "actors and critics read the base observation plus the frozen PMC filter's 8 Gaussians",
        *_card_filter_lines(card),
        *_card_departure_lines(card, team, variant),
        *_card_usage_lines(card, variant, folder),
        *_card_hash_lines(card),
        *_card_evaluation_lines(card),
    ]
    return "\n".join(lines) + "\n"


def _card_filter_lines(card: dict[str, Any]) -> list[str]:
    """Which filter the agents read (and the one refitted since, if any); the models shipped."""
    if card.get("agents_filter") and card.get("filter_refit"):
        return [
            f"(the filter they were trained with, fitted on the heuristic team's data, is `{card['agents_filter']}`",
            "and also travels inside every zip). One model per training seed; `"
            + card["default_model"]
            + "` is the first.",
            "",
            f"`{card['filter']}` is the filter refitted since ({card['filter_refit']['arch']}: the "
            "authors' layout), for new",
            "training runs and the filter-guided teams; the agents above do not read it:",
            f"`{card['filter_refit']['provenance']['command']}` (git revision",
            f"`{card['filter_refit']['provenance']['git_revision']}`), from `{card['filter_refit']['source']}`,",
            f"{card['filter_refit']['epochs_run']} epochs (best {card['filter_refit']['best_epoch']}, "
            f"validation NLL {card['filter_refit']['best_val_nll']:.3f}).",
            "",
        ]
    return [
        f"(the filter, fitted on the heuristic team's data, is `{card['filter']}` and also travels",
        "inside every zip). One model per training seed; `" + card["default_model"] + "` is the first.",
    ]


def _card_departure_lines(card: dict[str, Any], team: str, variant: str) -> list[str]:
    """A row other than the paper's PMC-Heu says so."""
    if variant == "PMC-Heu":
        return []
    return [
        "",
        f"This row departs from the paper's method ({team}; the block `{card['config_block']}`):",
        "see docs/design.md for what each part of its name changes, and the README for how",
        "it compares with its parts alone.",
        "",
    ]


def _card_usage_lines(card: dict[str, Any], variant: str, folder: str) -> list[str]:
    """How the models were made, how to retrain, load and watch one, and how to load it safely."""
    p = card["provenance"]
    return [
        "The zips carry no optimiser moments (half the size): they act exactly as trained, and",
        "training one further restarts Adam's running averages.",
        "",
        f"- Config: `{card['config_block']}`, budget {card['budget']} of the YAML's training length",
        f"- Produced by: `{p['command']}`",
        f"- Git revision: `{p['git_revision']}`; machine: {p['machine']}; date (UTC): {p['date_utc']}",
        f"- Retrain one: `python -m sb3_pmc.train --variant {variant} --seed 1000 -f logs`",
        "- Load: `from sb3_pmc.common.safe_load import load_maddpg; "
        f"model = load_maddpg('{folder}/FugitiveEscape-v0.zip')`",
        f"- Watch: `python -m sb3_pmc.enjoy --algo maddpg --env FugitiveEscape-v0 -f {folder}/`",
        "",
        "**Loading safely.** An SB3 zip keeps some fields (policy class and keyword arguments,",
        "spaces, schedules, noise, ...) as pickles, and `MADDPG.load` / `TD3.load` unpickle them:",
        "on a zip from someone else that means running whatever code they put in it, as with any",
        "pickle. `sb3_pmc.common.safe_load.load_maddpg(path, env=None, device='auto')` never unpickles a",
        "field: it rebuilds each one from the plain JSON beside it, through allow-lists of classes,",
        "refuses a field it cannot rebuild (naming it), reads the weights with",
        "`torch.load(weights_only=True)`, and first checks the file against the sha256 below. The",
        "model it returns predicts exactly as `MADDPG.load`'s and can be trained further.",
        "`make demo`, `python -m sb3_pmc.enjoy` and `python -m sb3_pmc.evaluate` load models this way.",
        "",
    ]


def _card_hash_lines(card: dict[str, Any]) -> list[str]:
    """The shipped files' sha256 table (none in a card without hashes)."""
    lines: list[str] = []
    if card.get("sha256"):
        lines += [
            "sha256 of the shipped files (checked before loading; re-record with",
            "`python -m sb3_pmc.reproduce --rehash-shipped DIR`):",
            "",
            *markdown_table(["file", "sha256"], ([f"`{n}`", f"`{d}`"] for n, d in card["sha256"].items())),
            "",
        ]
        if card.get("sha256_provenance"):
            h = card["sha256_provenance"]
            lines += [f"Hashes recorded by `{h['command']}` (git revision `{h['git_revision']}`).", ""]
    return lines


def _card_evaluation_lines(card: dict[str, Any]) -> list[str]:
    """Each model's evaluation on Table 3's episodes, and all seeds together."""
    s, env = card["row"]["summary"], card.get("env_kwargs")
    on = f" with {_env_text(env)}" if env else ""
    lines = [
        f"Evaluation on Table 3's episodes{on} (seeds {EVAL_SEED}+, deterministic actions; "
        f"{s['episodes'] // s['seeds']} per seed):",
        "",
    ]
    header = ["model", "training seed", "env steps", "detection rate", "closest distance", "reward"]
    table = []
    for name, m in card["models"].items():
        e, q = m["evaluation"], m[f"first_{CARD_CHECK_EPISODES}_episodes"]
        table.append([
            f"`{name}`", m["training_seed"], m["env_steps"], pm(e["detection_rate_mean"], e["detection_rate_std"]),
            pm(e["closest_distance_mean"], e["closest_distance_std"]), pm(e["reward_mean"], e["reward_std"], digits=2),
            pm(q["detection_rate_mean"], q["detection_rate_std"]),
        ])  # fmt: skip
    lines += markdown_table([*header, f"first {CARD_CHECK_EPISODES} episodes: detection rate"], table)
    lines += [
        "",
        f"All seeds: detection rate {s['detection_rate_mean']:.3f} ± {s['detection_rate_std']:.3f} over "
        f"episodes, {s['seed_detection_rate_mean']:.3f} ± {s['seed_detection_rate_std']:.3f} over seeds "
        + ("(the paper: 0.84 ± 0.12). See `results/table3.md` for every row." if not env else
           "(not the paper's game: it has one evader). The command's table3.md has every row."),
    ]  # fmt: skip
    return lines


def _env_text(env_kwargs: dict[str, Any] | None) -> str:
    """``n_evaders=2`` style, the env kwargs a table or card departs from the paper's game by."""
    return ", ".join(f"{k}={v!r}" for k, v in sorted((env_kwargs or {}).items()))


def _env_title(env_kwargs: dict[str, Any] | None) -> str:
    """A title's suffix: `` (n_evaders=2)`` for another game than the paper's, else empty."""
    return f" ({_env_text(env_kwargs)})" if env_kwargs else ""


# ---------------------------------------------------------------------------- tables
def claim_check(rows: list[dict[str, Any]], env_kwargs: dict[str, Any] | None = None) -> list[str]:
    """Sentences on the paper's claims, from the numbers (reference rows, not search teams,
    left out; on another game than the paper's, ``env_kwargs``, its claims are not checked)."""
    by = {r["team"]: r["summary"] for r in rows if not r.get("reference")}
    if env_kwargs:
        return [
            f"Not the paper's game ({_env_text(env_kwargs)}): the paper's claims are not checked.",
            *_departure_claims(by),
        ]
    if "PMC(Heu)+MADDPG" not in by:
        return [
            "PMC(Heu)+MADDPG was not trained: the paper's claims are not checked.",
            *_departure_claims(by),
        ]
    return [*_paper_claims(by), *_departure_claims(by)]


def _paper_claims(by: dict[str, dict[str, Any]]) -> list[str]:
    """The paper's claims on its own rows (``by``: each team's summary, PMC(Heu)+MADDPG's in it)."""
    out = []
    dr = by["PMC(Heu)+MADDPG"]["detection_rate_mean"]
    best = max(by, key=lambda t: by[t]["detection_rate_mean"])
    out.append(
        f"Best detection rate: {best} ({by[best]['detection_rate_mean']:.3f}); PMC(Heu)+MADDPG "
        f"{dr:.3f} — the paper's claim that it tracks best {'holds' if best == 'PMC(Heu)+MADDPG' else 'does NOT hold'}."
    )
    for other in ("Heuristic", "EED"):
        if other in by:
            o = by[other]["detection_rate_mean"]
            out.append(
                f"PMC(Heu)+MADDPG vs {other}: {dr:.3f} vs {o:.3f} ({'higher' if dr > o else 'NOT higher'})."
            )
    # the paper's claim is about the paper's rows; ours with departures are checked below
    paper_rows = [t for t in by if t.endswith("+MADDPG") and t in TABLE3]
    pmc_rows = [t for t in paper_rows if t.startswith("PMC(")]
    others = [t for t in paper_rows if t not in pmc_rows]
    if pmc_rows and others:
        worst_pmc = min(pmc_rows, key=lambda t: by[t]["detection_rate_mean"])
        best_other = max(others, key=lambda t: by[t]["detection_rate_mean"])
        holds = by[worst_pmc]["detection_rate_mean"] > by[best_other]["detection_rate_mean"]
        out.append(
            f"PMC variants vs FC / Detections / BaseObs: weakest PMC row {worst_pmc} "
            f"{by[worst_pmc]['detection_rate_mean']:.3f}, strongest other {best_other} "
            f"{by[best_other]['detection_rate_mean']:.3f} — {'holds' if holds else 'does NOT hold'}."
        )
    return out


def _departure_claims(by: dict[str, dict[str, Any]]) -> list[str]:
    """Our rows with departures from the paper against the heuristic, and against the scripted
    PMC(Heu)+Highest-Prob rule that the residual and cloned rows build on."""
    out = []
    ours = [t for t in by if t.endswith("+MADDPG") and t not in TABLE3]
    for other in ("Heuristic", "PMC(Heu)+Highest-Prob"):
        if other not in by:
            continue
        o = by[other]["detection_rate_mean"]
        for t in ours:
            d = by[t]["detection_rate_mean"]
            out.append(
                f"{t} (departures from the paper) vs {other}: {d:.3f} vs {o:.3f} ({'higher' if d > o else 'NOT higher'})."
            )
    return out


def _short_revision(rev: str) -> str:
    """12 hex digits, keeping a ``-dirty`` mark."""
    return rev[:12] + ("-dirty" if rev.endswith("-dirty") else "")


def table_markdown(result: dict[str, Any]) -> str:
    """``table3.md``: our rows, the paper's, the claim check and the stage times."""
    prov, env = result["provenance"], result.get("env_kwargs")
    lines = [
        f"# Table 3: search teams on Fugitive Escape{_env_title(env)}",
        "",
        *provenance_lines(prov, more=True),
        f"Budget: {result['budget']} (training {result['train_env_steps']} env steps per run, "
        f"seeds {', '.join(map(str, result['seeds']))}; {result['episodes']} evaluation episodes, "
        f"seeds {EVAL_SEED}..{EVAL_SEED + result['episodes'] - 1}, the same for every row)",
        "",
        "Mean ± std over episodes (learning rows: all seeds' episodes pooled; the column "
        "'over seeds' is mean ± std of the per-seed means). Paper: their Table 3.",
        "",
    ]
    if env:
        lines[-2] = lines[-2].replace(" Paper: their Table 3.", "")
        lines[-1:] = [
            f"Env: {_env_text(env)}, not the paper's game (its columns are left out); every row plays "
            "the same episodes of that env (with several evaders, the scripted teams split their "
            "searchers among the evaders: `sb3_pmc/teams/split.py`).",
            "",
        ]
    header = ["team", "detection rate", "over seeds", "closest distance", "reward"]
    header += ["paper: detection rate", "paper: closest distance", "paper: reward"]
    table = []
    for r in result["rows"]:
        s, p = r["summary"], (None if env else TABLE3.get(r["team"]))
        seeds = pm(s["seed_detection_rate_mean"], s["seed_detection_rate_std"]) if "seeds" in s else "—"
        paper = [pm(*p[m], digits=2) for m in METRICS] if p else ["—"] * len(METRICS)
        table.append([
            r["team"], pm(s["detection_rate_mean"], s["detection_rate_std"]), seeds,
            pm(s["closest_distance_mean"], s["closest_distance_std"]), pm(s["reward_mean"], s["reward_std"], digits=2),
            *paper,
        ])  # fmt: skip
    lines += markdown_table(header, table)
    lines += reference_lines(result["rows"])
    lines += ["", "## The paper's claims", ""] + [f"- {c}" for c in result["claims"]]
    if result.get("runs"):
        lines += [
            "",
            "## Training runs",
            "",
            f"Each run's record is in `{result.get('records', '')}` (reused by a later command with the "
            "same settings). Wall time: training only, this machine's or the recording machine's "
            "(0: trained by an earlier command).",
            "",
        ]
        header = ["row", "seed", "env steps", "training wall (min)", "evaluated model (its env steps)"]
        lines += markdown_table(
            [*header, "from record", "git"],
            (
                [
                    r["variant"], r["seed"], r.get("env_steps"), f"{(r.get('wall_s') or 0) / 60:.1f}",
                    f"`{Path(str(r.get('evaluated_model'))).name}` ({r.get('evaluated_env_steps', '?')})",
                    "yes" if r.get("from_record") else "no", f"`{_short_revision(str(r.get('git_revision')))}`",
                ]
                for r in result["runs"]
            ),
        )  # fmt: skip
    lines += ["", "## Wall time per stage", ""]
    lines += markdown_table(
        ["stage", "seconds"], ([k, f"{v:.0f}"] for k, v in result["stage_wall_s"].items())
    )
    lines += ["", "Reward: the env's summed team reward per step, averaged over the episode (not the"
              " paper's normalisation; see docs/design.md)."]  # fmt: skip
    if result.get("figures"):
        lines += ["", "## Figures", ""] + [f"- `{v}`" for v in result["figures"].values()]
    return "\n".join(lines) + "\n"


def table_csv(result: dict[str, Any]) -> str:
    """``table3.csv`` with provenance comment lines."""
    prov = result["provenance"]
    cols = [f"{m}_{s}" for m in METRICS for s in ("mean", "std")]
    seed_cols = [f"seed_{m}_{s}" for m in METRICS for s in ("mean", "std")]
    lines = [
        comment_header(prov).rstrip("\n"),
        ",".join(["team", "episodes", "seeds", *cols, *seed_cols, *(f"paper_{m}_{s}" for m in METRICS for s in ("mean", "std"))]),
    ]  # fmt: skip
    for r in result["rows"]:
        s, p = r["summary"], (None if result.get("env_kwargs") else TABLE3.get(r["team"]))
        vals = [r["team"], str(s["episodes"]), str(s.get("seeds", ""))]
        vals += [f"{s[c]:.6g}" for c in cols] + [f"{s[c]:.6g}" if c in s else "" for c in seed_cols]
        vals += [f"{p[m][i]:.6g}" if p else "" for m in METRICS for i in (0, 1)]
        lines.append(",".join(vals))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- main
def reproduce(
    budget: float = 1.0,
    seeds: list[int] | None = None,
    work: str | Path = "data",
    out: str | Path = "results",
    jobs: int = 2,
    conf: str | Path | None = None,
    variants: list[str] | None = None,
    reuse_filters: bool = False,
    ship: str | Path | None = None,
    progress: bool = True,
    episodes: int | None = None,
    records: str | Path | None = None,
    ship_variant: str = "PMC-Heu",
    filter_budget: float | None = None,
    storage: str | None = None,
    study_name: str = "table3",
    heartbeat_interval: int = 60,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run every stage; write ``<out>/table3.{md,csv,json}`` and ``<out>/figures/``.

    :param budget: scales every stage (1: the published sizes and the YAML's training length).
    :param seeds: training seeds (default 1000, 2000, 3000).
    :param work: datasets, filters, training logs (and TensorBoard logs in ``<work>/tensorboard``).
    :param out: where the table and figures go.
    :param jobs: training runs in parallel (one torch thread each).
    :param conf: the MADDPG YAML (default ``zoo_configs/maddpg.yml``).
    :param variants: learning rows to train (default all six).
    :param reuse_filters: keep ``<work>/filters/{fc,pmc}_{random,heuristic}.pt`` if present.
    :param ship: copy the PMC(Heu) filter and models into this folder with a model card.
    :param progress: progress bars.
    :param episodes: evaluation episodes per row (default 50 x budget, at least 2).
    :param records: the runs' records (default ``<out>/table3_runs``; see
        :mod:`sb3_pmc.paper.table3_records`): a run with a matching record is reused, a finished
        one gets its record at once, so the command can stop and go on on another machine.
    :param ship_variant: the learning row whose models ``ship`` receives.
    :param filter_budget: scales the filter stage alone (default ``budget``).
    :param storage: an Optuna storage URL: the runs become a queue of trials of study
        ``study_name`` that any number of workers drain (:mod:`sb3_pmc.paper.table3_queue`);
        ``None``: trained here, ``jobs`` at a time.
    :param study_name: the queue's study.
    :param heartbeat_interval: seconds between a queued run's heartbeats (a run whose worker
        is silent for two of them is run again by another worker).
    :param env_kwargs: the env of every row's episodes (default the paper's game), e.g.
        ``{"n_evaders": 2}``; each variant's block must train on it (checked before training).
    """
    settings = Table3Settings.checked(**locals())  # the arguments above, checked
    return _run_stages(settings)


@dataclass(frozen=True)
class Table3Settings:
    """:func:`reproduce`'s arguments checked and completed (defaults filled in, paths as
    :class:`~pathlib.Path`, ``n_episodes`` scaled), what every stage reads; the parameters
    are :func:`reproduce`'s."""

    budget: float
    seeds: list[int]
    work: Path
    out: Path
    jobs: int
    conf: Path
    variants: list[str]
    reuse_filters: bool
    ship: Path | None
    progress: bool
    n_episodes: int
    records: Path
    ship_variant: str
    filter_budget: float | None
    storage: str | None
    study_name: str
    heartbeat_interval: int
    env_kwargs: dict[str, Any]

    @classmethod
    def checked(
        cls, *, seeds, work, out, conf, variants, ship, episodes, records, env_kwargs, **rest
    ) -> Table3Settings:
        """The settings of :func:`reproduce`'s keyword arguments (the same names).

        :raises ValueError: a bad budget, count, variant or repeated seed (the flag named).
        """
        from sb3_pmc.zoo.experiment import DEFAULT_CONF

        budget, filter_budget = rest["budget"], rest["filter_budget"]
        if budget <= 0:
            raise ValueError(f"--budget must be > 0, got {budget}")
        if filter_budget is not None and filter_budget <= 0:
            raise ValueError(f"--filter-budget must be > 0, got {filter_budget}")
        if episodes is not None and episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {episodes}")
        if rest["jobs"] < 1:
            raise ValueError(f"--jobs must be >= 1, got {rest['jobs']}")
        if rest["heartbeat_interval"] < 1:
            raise ValueError(f"--heartbeat-interval must be >= 1 s, got {rest['heartbeat_interval']}")
        from fugitive_escape.config import FugitiveConfig

        env_kwargs = dict(env_kwargs or {})
        FugitiveConfig.from_kwargs(**env_kwargs)  # a bad key or value is refused here, by name
        conf = Path(conf or DEFAULT_CONF)
        seeds = list(seeds or DEFAULT_SEEDS)
        known = [v for v, _, _ in LEARNING_ROWS]
        # by default every row of this table's env (the several-evader rows only with theirs)
        variants = list(variants or [v for v in known if _plays(conf, v, env_kwargs)])
        unknown = sorted(set(variants) - set(known))
        if unknown:
            raise ValueError(f"unknown variant(s) {unknown}; choose from {known}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"--seeds must differ, got {seeds}")
        out = Path(out)
        return cls(
            env_kwargs=env_kwargs,
            seeds=seeds,
            work=Path(work),
            out=out,
            conf=conf,
            variants=variants,
            ship=None if ship is None else Path(ship),
            n_episodes=episodes or _scaled(50, budget, 2),
            records=Path(records) if records is not None else out / "table3_runs",
            **rest,
        )


def _run_stages(s: Table3Settings) -> dict[str, Any]:
    """Filters, (the queue), training, evaluation, figures, (the shipped models), then the files."""
    prov = provenance()
    walls: dict[str, float] = {}
    filters = _timed(
        walls, "filters (datasets + FC/PMC fits)",
        stage_filters, s.work, s.budget, s.reuse_filters, s.progress, s.variants, s.filter_budget,
    )  # fmt: skip
    queue = None
    if s.storage is not None:
        queue = _timed(walls, "queue (this worker's runs, waiting for the others')", _stage_queue, s)
    runs = _timed(
        walls, "training + evaluation of the learning runs",
        stage_training, s.work, s.budget, s.seeds, s.jobs, s.conf, s.variants, s.progress, s.records, s.n_episodes,
        s.env_kwargs,
    )  # fmt: skip
    rows = _timed(
        walls, "evaluation of the scripted teams",
        stage_evaluation, s.work, runs, s.n_episodes, s.progress, s.env_kwargs,
    )  # fmt: skip
    result: dict[str, Any] = {
        "provenance": prov,
        "budget": s.budget,
        "filter_budget": s.budget if s.filter_budget is None else s.filter_budget,
        "seeds": s.seeds,
        "episodes": s.n_episodes,
        "train_env_steps": _scaled(_block_steps(s.conf, s.variants[0])[0], s.budget, 400),
        "filters": filters,
        "runs": [run_summary(r) for r in runs],
        "records": str(s.records),
        "queue": queue,
        "rows": rows,
        "claims": claim_check(rows, s.env_kwargs),
        "stage_wall_s": walls,
    }
    if s.env_kwargs:
        result["env_kwargs"] = s.env_kwargs
    result["figures"] = _timed(walls, "figures", stage_figures, s.work, s.out, runs, rows, s.env_kwargs)
    if s.ship is not None:
        result["pretrained"] = _timed(
            walls, "pretrained",
            stage_pretrained, s.ship, s.work, runs, rows, prov, s.budget, s.ship_variant, s.env_kwargs,
        )  # fmt: skip
    write_json(s.out / "table3.json", result)
    write_text(s.out / "table3.csv", table_csv(result))
    write_text(s.out / "table3.md", table_markdown(result))
    return result


def _timed(walls: dict[str, float], name: str, stage, *args):
    """``stage(*args)``, its wall time kept as ``walls[name]``."""
    t0 = time.perf_counter()
    value = stage(*args)
    walls[name] = time.perf_counter() - t0
    return value


def _stage_queue(s: Table3Settings) -> Any:
    """The runs as a queue of trials that every worker drains (:mod:`sb3_pmc.paper.table3_queue`)."""
    from sb3_pmc.paper.table3_queue import run_queue

    planned = plan_training(s.work, s.budget, s.seeds, s.conf, s.variants, s.n_episodes, s.env_kwargs)
    return run_queue(planned, s.records, s.n_episodes, s.storage, s.study_name, s.heartbeat_interval)
