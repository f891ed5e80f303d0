"""Records of finished Table 3 runs, so that ``python -m sb3_pmc.reproduce`` can stop and go on
later, on another machine (``--records DIR``, default ``<out>/table3_runs``).

A record, ``<records>/<variant>_s<seed>.json``, is what a learning row needs from one
(variant, training seed) once the run is trained and evaluated: the per-episode metrics of
the evaluated model on Table 3's evaluation episodes, the training curve of the figure (team
reward and detection rate per training episode), the validation curve, the wall time and
where it came from. It is small (tens of kB; never a model or a replay buffer), so the
records are committed and a later ``reproduce`` with the same settings reuses them: it
neither trains nor evaluates that run again.

A record is reused only when its key matches: a sha256 over everything that defines the
result (the variant's validated YAML block after the run's overrides, with the filter
checkpoint's path replaced by the sha256 of its file; the seed, env steps and
``learning_starts``; the evaluation episodes and their first seed). Another budget, a refitted
filter or an edited block is a new key, and the run is trained again. The code revision is
not in the key (the record names it). A record that is not valid JSON, or lacks a field, is
refused with an error naming the file: delete it to train that run again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common import records as common_records
from sb3_pmc.common.provenance import provenance
from sb3_pmc.common.records import file_sha256, payload_key

#: fields every record holds (a file without one of them is refused)
RECORD_FIELDS = ("key", "variant", "seed", "env_steps", "episodes", "training_curve", "wall_s", "provenance")
#: digits kept of the per-episode training curve (the figure's rolling means need no more)
CURVE_DIGITS = 4


def run_key(block: dict[str, Any], seed: int, n_episodes: int, eval_seed: int) -> str:
    """sha256 over what defines a Table 3 run's record.

    :param block: the run's validated YAML block after its overrides (``n_timesteps`` and
        ``learning_starts`` included), with any filter checkpoint path already replaced by its
        file's sha256 (see :func:`block_for_key`).
    :param seed: training seed.
    :param n_episodes: Table 3 evaluation episodes.
    :param eval_seed: seed of the first evaluation episode.
    """
    return payload_key({"block": block, "seed": seed, "episodes": n_episodes, "eval_seed": eval_seed})


def block_for_key(block: dict[str, Any]) -> dict[str, Any]:
    """``block`` with its extractor's ``filter_checkpoint`` path replaced by the file's sha256
    (the same filter under another path is the same run; a refitted one is not).

    :raises FileNotFoundError: the checkpoint the block names does not exist.
    """
    block = json.loads(json.dumps(block, default=str))  # a deep copy of plain values
    extractor = (block.get("policy_kwargs") or {}).get("features_extractor") or {}
    path = extractor.get("filter_checkpoint")
    if path is not None:
        if not Path(path).is_file():
            raise FileNotFoundError(f"filter checkpoint {path} (named by the run's block) does not exist")
        extractor["filter_checkpoint"] = {"sha256": file_sha256(path)}
    return block


def record_path(records: Path, variant: str, seed: int) -> Path:
    """Where the record of (``variant``, ``seed``) lives."""
    return Path(records) / f"{variant}_s{seed}.json"


def read_record(path: Path, key: str) -> dict[str, Any] | None:
    """The record at ``path`` if it is for ``key``; ``None`` if there is none or it is stale
    (another key: other settings).

    :raises ValueError: the file is not a JSON object with every field of
        :data:`RECORD_FIELDS` (a corrupt record is refused, never guessed at).
    """
    return common_records.read_record(
        path, key, refuse_as="Table 3 run record", redo="train that run again", fields=RECORD_FIELDS
    )


def training_curve(progress_csv: Path) -> dict[str, list[float]]:
    """The training figure's per-episode columns of a run's ``progress_episodes.csv``,
    rounded to :data:`CURVE_DIGITS` significant digits."""
    from sb3_pmc.paper.figures import read_progress

    data = read_progress(progress_csv)
    return {c: [float(f"{v:.{CURVE_DIGITS}g}") for v in data[c]] for c in data}


def validation_curve(run_dir: Path) -> dict[str, list[float]]:
    """The run's evaluations on validation episodes: env steps, and the detection rate, team
    reward and closest distance of each evaluation (mean over its episodes), and for a filter
    variant the filter's log-likelihood of the true evader positions on those episodes;
    ``{}`` for a run without ``evaluations.npz``. The learning ablation's records use it too."""
    from sb3_pmc.zoo.callbacks import read_evaluations

    path = run_dir / "evaluations.npz"
    if not path.is_file():
        return {}
    history = read_evaluations(path)
    out: dict[str, list[float]] = {"env_steps": [int(s) for s in history["timesteps"]]}
    for name, field in (
        ("detection_rate", "detection_rate"),
        ("team_reward", "results"),
        ("closest_distance", "closest_distance"),
    ):
        out[name] = [float(np.nanmean(np.asarray(row, dtype=float))) for row in history[field]]
    if "filter_ll" in history:  # the filter's LL on the team's own validation episodes
        out["filter_ll"] = [float(v) for v in np.asarray(history["filter_ll"], dtype=float).ravel()]
    return out


def make_record(
    key: str,
    variant: str,
    seed: int,
    env_steps: int,
    run_dir: Path,
    evaluated_model: Path,
    evaluated_env_steps: int,
    episodes: list[dict[str, Any]],
    wall_s: float,
    command: list[str],
) -> dict[str, Any]:
    """The record of one trained and evaluated run.

    :param key: :func:`run_key` of the run.
    :param variant: the ``maddpg.yml`` variant.
    :param seed: training seed.
    :param env_steps: env steps it was trained for.
    :param run_dir: the run folder (``progress_episodes.csv``, ``evaluations.npz``).
    :param evaluated_model: the model evaluated on Table 3's episodes.
    :param evaluated_env_steps: the env steps that model had trained for (where the
        validation-chosen checkpoint was).
    :param episodes: that evaluation's per-episode metrics.
    :param wall_s: training wall time (seconds; 0 for a run trained before this command).
    :param command: the training command line.
    """
    return {
        "key": key,
        "variant": variant,
        "seed": seed,
        "env_steps": env_steps,
        "run": str(run_dir),
        "evaluated_model": str(evaluated_model),
        "evaluated_env_steps": evaluated_env_steps,
        "episodes": episodes,
        "training_curve": training_curve(run_dir / "progress_episodes.csv"),
        "validation_curve": validation_curve(run_dir),
        "wall_s": wall_s,
        "provenance": provenance(" ".join(command)),
    }


def write_record(records: Path, record: dict[str, Any]) -> Path:
    """Write ``record`` atomically to its :func:`record_path`."""
    return common_records.write_record(record_path(records, record["variant"], record["seed"]), record)
