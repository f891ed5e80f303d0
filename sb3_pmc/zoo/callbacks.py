"""Callbacks of the zoo-style training loop; every frequency is in env steps.

- :class:`DetectionEvalCallback`: every ``eval_freq`` env steps, a few fixed evaluation episodes
  (seeds :data:`VALIDATION_SEED` + i, disjoint from training, from the datasets and from
  the Table-3 test seeds of :mod:`sb3_pmc.evaluate`); logs ``eval/team_reward``,
  ``eval/detection_rate``, ``eval/closest_distance`` (and ``eval/filter_ll`` with a filter),
  appends to ``evaluations.npz`` and keeps ``best_model.zip`` — the model with the highest
  mean evaluation *team reward* (the quantity MADDPG maximises), compared like for like
  (:func:`beats_best`: when ``--resume --eval-episodes`` changed the episode count, on the
  episodes both evaluations share, the same seeds). It also evaluates once at
  the end of training unless an evaluation fell at or past the run's target (SB3 ends up
  to one rollout past it; ``eval_at_end``), so every finished run has both files.
- :class:`AtomicCheckpointCallback`: ``rl_model_<env steps>_steps.zip`` every ``save_freq`` env
  steps, written atomically (temp file in the same folder, then ``os.replace``).
- :class:`EpisodeLogCallback`: one line per finished training episode (copy) in
  ``progress_episodes.csv`` (episode number and env steps: the curve "team reward vs
  training episodes") and TensorBoard ``rollout/team_reward`` / ``rollout/detection_rate``
  (the mean of the episodes that ended at that env step).
- :class:`TensorBoardStepsCallback`: puts SB3's own scalars on the env-step axis and, on
  resume, drops the points the killed session wrote past the resumed model
  (:func:`drop_tensorboard_events_after`).
- :class:`NoiseDecayCallback`: the ``lin_`` exploration-noise schedule (any of the noises).
- :class:`EnvStepProgressBarCallback`: a tqdm bar over env steps.

``evaluations.npz``: one row per evaluation. ``timesteps`` (env steps), ``agent_timesteps``
(SB3's rows), ``n_episodes`` and ``filter_ll`` (with a filter) are 1-D; the per-episode
arrays (:data:`PER_EPISODE_KEYS`: ``results`` = team rewards, ``ep_lengths``,
``detection_rate``, ``closest_distance``, ``reached_hideout``) are ``(evaluations,
episodes)``. When the episode count changed along the run (``--resume --eval-episodes``),
the shorter rows are padded at the end with NaN (those arrays are then float: use
``np.nanmean``, or the first ``n_episodes[i]`` entries of row ``i``).

TensorBoard steps: **every scalar's step is the env-step count** (the unit of the YAML and
the flags), one x-axis for all groups: ``eval/*`` and ``diag/*`` at each evaluation,
``rollout/*`` at each step where training episodes ended, SB3's own ``train/*`` (the
online filter's ``train/filter_nll`` included) and ``time/*`` at each log dump (SB3 writes
its ``num_timesteps``, in agent rows; :class:`EnvStepsTensorBoardFormat` divides it by the
agents per copy; the value of ``time/fps`` stays SB3's, agent rows per second). A resumed run writes to the same TensorBoard folder and goes on from the
resumed model's env steps: the points a killed session wrote past them are removed first,
so every tag's steps increase, with no point twice.
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat
from stable_baselines3.common.save_util import save_to_pkl
from tqdm import tqdm

from sb3_pmc.common.provenance import atomic_write, atomic_write_bytes
from sb3_pmc.evaluation.evaluation import evaluate_policy_episodes
from sb3_pmc.maddpg.noise import set_noise_scale
from sb3_pmc.zoo.config import LinearSchedule

#: First seed of the evaluation episodes run during training (model selection). Disjoint
#: from the dataset seeds (0-299, 500-599), from sb3_pmc.evaluate's test seeds (100 000 +)
#: and from training seeds (checked by the training loop).
VALIDATION_SEED = 200_000
EPISODE_CSV_FIELDS = (
    "episode",
    "env_steps",
    "team_reward",
    "detection_rate",
    "closest_distance",
    "length",
    "reached_hideout",
)
#: the per-episode arrays of ``evaluations.npz`` and the type of their entries
PER_EPISODE_KEYS: dict[str, type] = {
    "results": float,
    "ep_lengths": int,
    "detection_rate": float,
    "closest_distance": float,
    "reached_hideout": bool,
}


def beats_best(rewards: list[float], best: list[float]) -> bool:
    """Whether an evaluation's episode team rewards beat the best evaluation's, like for like.

    Evaluation episode ``i`` always has seed :data:`VALIDATION_SEED` + ``i``, so two
    evaluations of different episode counts (``--resume --eval-episodes``) share their first
    ``min(len(rewards), len(best))`` episodes: the means compared are over those, never a
    mean of 2 episodes against one of 4.

    :param rewards: the new evaluation's team rewards, episode by episode.
    :param best: the best evaluation's.
    """
    k = min(len(rewards), len(best))
    return float(np.mean(rewards[:k])) > float(np.mean(best[:k]))


def env_steps_of(model: BaseAlgorithm) -> int:
    """Env steps done by ``model`` (SB3's ``num_timesteps`` counts one row per agent)."""
    return model.num_timesteps // getattr(model, "n_agents", 1)


def atomic_save_model(model: BaseAlgorithm, path: str | os.PathLike) -> Path:
    """``model.save(path)``, atomically: a reader never sees a half-written zip.

    :param model: the model.
    :param path: destination, ending in ``.zip``.
    """
    return atomic_write(path, model.save)


def atomic_save_replay_buffer(model, path: str | os.PathLike) -> Path:
    """The model's replay buffer pickled to ``path`` (``.pkl``), atomically."""
    return atomic_write(path, lambda f: save_to_pkl(f, model.replay_buffer))


def tensorboard_writer(logger: Logger):
    """The ``SummaryWriter`` behind SB3's logger, or ``None`` without TensorBoard output."""
    for fmt in getattr(logger, "output_formats", []):
        if isinstance(fmt, TensorBoardOutputFormat):
            return fmt.writer
    return None


class EnvStepsTensorBoardFormat(TensorBoardOutputFormat):
    """SB3's TensorBoard output with the step in env steps: SB3's logger dumps at its
    ``num_timesteps`` (agent rows), which this divides by the agents per env copy.

    :param inner: SB3's TensorBoard output; its ``SummaryWriter`` is reused (no new file).
    :param n_agents: agents per env copy.
    """

    def __init__(self, inner: TensorBoardOutputFormat, n_agents: int) -> None:
        # no super().__init__(): it would open a second SummaryWriter in the same folder
        self.writer = inner.writer
        self._is_closed = False
        self.n_agents = int(n_agents)

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        super().write(key_values, key_excluded, step // self.n_agents)


def drop_tensorboard_events_after(
    folder: str | os.PathLike, max_step: int, since: float | None = None
) -> int:
    """Remove the summaries past ``max_step`` from the event files under ``folder`` (each
    rewritten atomically; files with none are left as they are): a resumed run then goes on
    from ``max_step`` without a second point at any step, in any TensorBoard reader.

    :param folder: a TensorBoard run folder (``<tb>/<name>/MADDPG_<n>``).
    :param max_step: the last step kept.
    :param since: only files opened at or after this time (``time.time()``; their first
        record's wall time): SB3 picks the newest ``MADDPG_<n>`` folder, which is another
        run's when the resumed one had none there, and that run's points are left alone.
    :return: the number of summaries removed.
    """
    # local: only a resume reads event files
    from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
    from tensorboard.compat.proto.event_pb2 import Event
    from tensorboard.summary.writer.record_writer import RecordWriter

    removed = 0
    for path in sorted(Path(folder).rglob("events.out.tfevents.*")):
        # the records as written (the parsing loader would convert them); a file cut by a
        # kill ends in a partial record, which the loader stops before
        records = list(RawEventFileLoader(str(path)).Load())
        events = [Event.FromString(r) for r in records]
        if since is not None and (not events or events[0].wall_time < since):
            continue
        kept = [
            r
            for r, e in zip(records, events, strict=True)
            if not (e.HasField("summary") and e.step > max_step)
        ]
        if len(kept) == len(records):
            continue
        removed += len(records) - len(kept)

        def write(f, kept=kept) -> None:
            writer = RecordWriter(f)
            for record in kept:
                writer.write(record)

        atomic_write(path, write)
    return removed


class TensorBoardStepsCallback(BaseCallback):
    """Every scalar on one x-axis, env steps: SB3's TensorBoard output is replaced by an
    :class:`EnvStepsTensorBoardFormat` at the start of training; with ``resumed_at``, the
    points past it (written by a killed session after its last save) are removed first.

    :param resumed_at: the resumed model's env steps (``None``: a new run, nothing removed).
    :param since: the run's start (``time.time()``): event files opened before it belong to
        another run and are left as they are (see :func:`drop_tensorboard_events_after`).
    """

    def __init__(self, resumed_at: int | None = None, since: float | None = None) -> None:
        super().__init__()
        self.resumed_at = resumed_at
        self.since = since
        #: the summaries removed from the TensorBoard folder at the start
        self.removed = 0

    def _init_callback(self) -> None:
        formats = self.model.logger.output_formats
        for i, fmt in enumerate(formats):
            if isinstance(fmt, TensorBoardOutputFormat) and not isinstance(fmt, EnvStepsTensorBoardFormat):
                formats[i] = EnvStepsTensorBoardFormat(fmt, getattr(self.model, "n_agents", 1))
                if self.resumed_at is not None:
                    self.removed += drop_tensorboard_events_after(
                        fmt.writer.log_dir, self.resumed_at, self.since
                    )

    def _on_step(self) -> bool:
        return True


class _EveryEnvSteps(BaseCallback):
    """Fires :meth:`_trigger` when the env-step count crosses a multiple of ``freq``
    (counted from 0, so a resumed run keeps the same schedule)."""

    def __init__(self, freq: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        if freq < 1:
            raise ValueError(f"freq must be >= 1 env steps, got {freq}")
        self.freq = int(freq)
        self._next = freq

    def _init_callback(self) -> None:
        self._next = (env_steps_of(self.model) // self.freq + 1) * self.freq

    def _on_step(self) -> bool:
        steps = env_steps_of(self.model)
        if steps >= self._next:
            self._next = (steps // self.freq + 1) * self.freq
            self._trigger(steps)
        return True

    def _trigger(self, env_steps: int) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class AtomicCheckpointCallback(_EveryEnvSteps):
    """Save ``<prefix>_<env steps>_steps.zip`` every ``save_freq`` env steps, atomically.

    :param save_freq: env steps between checkpoints.
    :param save_path: the run folder.
    :param name_prefix: file name prefix (the zoo's ``rl_model``).
    :param save_replay_buffer: also ``<prefix>_replay_buffer_<env steps>_steps.pkl``; only
        the newest is kept (they are large).
    :param verbose: print a line per checkpoint.
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str | os.PathLike,
        name_prefix: str = "rl_model",
        save_replay_buffer: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(save_freq, verbose)
        self.save_path = Path(save_path)
        self.name_prefix = name_prefix
        self.save_replay_buffer = save_replay_buffer
        self.last_path: Path | None = None

    def _trigger(self, env_steps: int) -> None:
        self.last_path = atomic_save_model(
            self.model, self.save_path / f"{self.name_prefix}_{env_steps}_steps.zip"
        )
        if self.save_replay_buffer:
            new = self.save_path / f"{self.name_prefix}_replay_buffer_{env_steps}_steps.pkl"
            atomic_save_replay_buffer(self.model, new)
            for old in self.save_path.glob(f"{self.name_prefix}_replay_buffer_*_steps.pkl"):
                if old != new:
                    old.unlink(missing_ok=True)
        if self.verbose:
            print(f"Saving model checkpoint to {self.last_path}")


class DetectionEvalCallback(_EveryEnvSteps):
    """Evaluate every ``eval_freq`` env steps on fixed episodes; keep the best model (the
    highest mean team reward, as SB3's ``EvalCallback`` does; the detection rate is logged too).

    :param eval_freq: env steps between evaluations.
    :param n_eval_episodes: episodes per evaluation (seeds ``seed .. seed + n - 1``).
    :param env_kwargs: the training env's arguments.
    :param save_path: the run folder (``best_model.zip``, ``evaluations.npz``).
    :param seed: first evaluation seed.
    :param verbose: print a line per evaluation.
    :param eval_at_end: evaluate when training ends, unless the last evaluation was at or
        past the target ``total_timesteps`` (or, for a run stopped early, at its last step);
        ``False``: end without one, as the training loop does on Ctrl-C.
    :param diagnostics_episodes: also log :func:`sb3_pmc.evaluation.diagnostics.diagnostics_scalars`
        (the parties' swap gap, distance / r100, losses of contact, the critics' action
        alignment) on this many of the same validation episodes, as ``diag/*`` scalars
        (0: off; each costs about two more evaluations of that size).
    """

    def __init__(
        self,
        eval_freq: int,
        n_eval_episodes: int,
        env_kwargs: dict[str, Any],
        save_path: str | os.PathLike,
        seed: int = VALIDATION_SEED,
        verbose: int = 0,
        eval_at_end: bool = True,
        diagnostics_episodes: int = 0,
    ) -> None:
        super().__init__(eval_freq, verbose)
        if n_eval_episodes < 1:
            raise ValueError(f"n_eval_episodes must be >= 1, got {n_eval_episodes}")
        if diagnostics_episodes < 0:
            raise ValueError(f"diagnostics_episodes must be >= 0, got {diagnostics_episodes}")
        self.diagnostics_episodes = diagnostics_episodes
        self.n_eval_episodes = n_eval_episodes
        self.env_kwargs = dict(env_kwargs)
        self.save_path = Path(save_path)
        self.seed = seed
        self.eval_at_end = eval_at_end
        self.history: dict[str, list] = {}
        self.best_mean_reward = -np.inf
        #: the team rewards, episode by episode, and the env steps of the best evaluation
        self.best_rewards: list[float] | None = None
        self.best_steps: int | None = None
        #: env steps of the newest evaluation (``None`` before the first)
        self.last_eval_steps: int | None = None

    def _init_callback(self) -> None:
        super()._init_callback()
        # A resumed run appends to its evaluations (those past the checkpoint are dropped)
        path = self.save_path / "evaluations.npz"
        if path.exists() and not self.history:
            self.history = read_evaluations(path, max_env_steps=env_steps_of(self.model))
            # the best as the run chose it, evaluation after evaluation (:func:`beats_best`)
            for steps, rewards in zip(
                self.history.get("timesteps", []), self.history.get("results", []), strict=True
            ):
                if self.best_rewards is None or beats_best(rewards, self.best_rewards):
                    self._set_best(rewards, int(steps))
            if self.history.get("timesteps"):
                self.last_eval_steps = int(self.history["timesteps"][-1])
            if (
                self.verbose
                and self.best_rewards is not None
                and len(self.best_rewards) != self.n_eval_episodes
            ):
                k = min(len(self.best_rewards), self.n_eval_episodes)
                print(
                    f"best_model.zip: the evaluation at {self.best_steps} env steps had "
                    f"{len(self.best_rewards)} episodes, these have {self.n_eval_episodes}: compared "
                    f"on the {k} they share (seeds {self.seed}..{self.seed + k - 1})"
                )

    def _set_best(self, rewards: list[float], steps: int) -> None:
        self.best_rewards = [float(r) for r in rewards]
        self.best_steps = steps
        self.best_mean_reward = float(np.mean(rewards))

    def _on_training_end(self) -> None:
        if not self.eval_at_end:
            return
        # SB3 stops at the end of the rollout that reaches the target: an evaluation at or
        # past the target is the final one (a run stopped early needs one at its last step)
        n_agents = getattr(self.model, "n_agents", 1)
        final = min(self.model._total_timesteps // n_agents, env_steps_of(self.model))
        if self.last_eval_steps is None or self.last_eval_steps < final:
            self.evaluate()

    def filter_module(self):
        """The frozen filter of the actor's features extractor, or ``None``."""
        extractor = getattr(getattr(self.model, "actor", None), "features_extractor", None)
        return getattr(extractor, "filter", None) if getattr(extractor, "variant", None) == "filter" else None

    def evaluate(self) -> dict[str, float]:
        """Run the evaluation episodes now; log, save and return the means."""
        start = time.perf_counter()
        filt = self.filter_module()
        if filt is None:
            episodes = evaluate_policy_episodes(
                self.model, self.n_eval_episodes, self.seed, self.env_kwargs, batch=10, progress=False
            )
            filter_ll = None
        else:
            episodes, filter_ll = evaluate_filter_episodes(
                self.model, filt, self.n_eval_episodes, self.seed, self.env_kwargs
            )
        steps = env_steps_of(self.model)
        rewards = [float(e["reward"]) for e in episodes]
        means = {
            "team_reward": float(np.mean(rewards)),
            "detection_rate": float(np.mean([e["detection_rate"] for e in episodes])),
            "closest_distance": float(np.mean([e["closest_distance"] for e in episodes])),
            "length": float(np.mean([e["length"] for e in episodes])),
            "reached_hideout": float(np.mean([e["reached_hideout"] for e in episodes])),
        }
        if filter_ll is not None:
            means["filter_ll"] = filter_ll

        writer = tensorboard_writer(self.logger)
        for name, value in means.items():
            self.logger.record(f"eval/{name}", value, exclude=("tensorboard",))  # stdout table
            if writer is not None:
                writer.add_scalar(f"eval/{name}", value, steps)
        diagnostics: dict[str, float] = {}
        if self.diagnostics_episodes:
            from sb3_pmc.evaluation.diagnostics import diagnostics_scalars  # local: it imports the evaluation

            diagnostics = diagnostics_scalars(
                self.model, self.diagnostics_episodes, self.seed, self.env_kwargs
            )
            for name, value in diagnostics.items():
                self.logger.record(f"diag/{name}", value, exclude=("tensorboard",))
                if writer is not None:
                    writer.add_scalar(f"diag/{name}", value, steps)
        if writer is not None:
            writer.flush()

        record = {
            "timesteps": steps,
            "agent_timesteps": self.model.num_timesteps,
            "n_episodes": len(episodes),
            "results": rewards,
            "ep_lengths": [int(e["length"]) for e in episodes],
            "detection_rate": [float(e["detection_rate"]) for e in episodes],
            "closest_distance": [float(e["closest_distance"]) for e in episodes],
            "reached_hideout": [bool(e["reached_hideout"]) for e in episodes],
        }
        if filter_ll is not None:
            record["filter_ll"] = filter_ll
        for key, value in record.items():
            self.history.setdefault(key, []).append(value)
        self.last_eval_steps = steps
        write_evaluations(self.save_path / "evaluations.npz", self.history)

        new_best = self.best_rewards is None or beats_best(rewards, self.best_rewards)
        compared = ""
        if self.best_rewards is not None and len(self.best_rewards) != len(rewards):
            k = min(len(self.best_rewards), len(rewards))
            compared = f" (compared with the best, at {self.best_steps} env steps, on the first {k} episodes)"
        if new_best:
            self._set_best(rewards, steps)
            atomic_save_model(self.model, self.save_path / "best_model.zip")
        if self.verbose:
            extra = f", filter LL {filter_ll:.3f}" if filter_ll is not None else ""
            print(
                f"Eval at {steps} env steps ({len(episodes)} episodes, {time.perf_counter() - start:.1f} s): "
                f"team reward {means['team_reward']:.3f}, detection rate {means['detection_rate']:.3f}, "
                f"closest distance {means['closest_distance']:.3f}{extra}"
                + (" - new best" if new_best else "")
                + compared
            )
        return means

    def _trigger(self, env_steps: int) -> None:
        self.evaluate()


def _rows_to_array(rows: list) -> np.ndarray:
    """One array of a column of evaluations; rows of different lengths padded with NaN."""
    if any(np.ndim(r) == 0 for r in rows) or len({len(r) for r in rows}) <= 1:
        return np.asarray(rows)  # scalars, or rows of one length: exact dtypes
    out = np.full((len(rows), max(len(r) for r in rows)), np.nan)
    for i, row in enumerate(rows):
        out[i, : len(row)] = row
    return out


def write_evaluations(path: str | os.PathLike, history: dict[str, list]) -> Path:
    """Write ``evaluations.npz`` atomically (ragged per-episode rows padded with NaN).

    :param path: the file.
    :param history: one list per key, one entry per evaluation (a list for the per-episode keys).
    """
    buf = io.BytesIO()
    np.savez(buf, **{k: _rows_to_array(v) for k, v in history.items()})
    return atomic_write_bytes(path, buf.getvalue())


def read_evaluations(path: str | os.PathLike, max_env_steps: int | None = None) -> dict[str, list]:
    """Read ``evaluations.npz`` back into lists, the NaN padding removed.

    :param path: the file.
    :param max_env_steps: keep only the evaluations at or before this many env steps.
    :return: one list per key, one entry per evaluation; the per-episode entries are lists
        of ``n_episodes`` values of their type (:data:`PER_EPISODE_KEYS`).
    """
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    if max_env_steps is not None:
        keep = arrays["timesteps"] <= max_env_steps
        arrays = {k: v[keep] for k, v in arrays.items()}
    # files written before n_episodes existed have rows of one length
    counts = arrays.get("n_episodes", [np.shape(r)[0] for r in arrays["results"]])
    history: dict[str, list] = {}
    for key, rows in arrays.items():
        if key in PER_EPISODE_KEYS:
            cast = PER_EPISODE_KEYS[key]
            history[key] = [[cast(x) for x in row[: int(n)]] for row, n in zip(rows, counts, strict=True)]
        else:
            history[key] = rows.tolist()
    history["n_episodes"] = [int(n) for n in counts]
    return history


def evaluate_filter_episodes(
    model, filt: th.nn.Module, n_episodes: int, seed: int, env_kwargs: dict[str, Any], batch: int = 10
) -> tuple[list[dict[str, Any]], float]:
    """:func:`sb3_pmc.evaluation.evaluation.evaluate_policy_episodes` (same seeds, same metrics), plus the
    filter's mean log-likelihood of the true evader position over every searcher observation
    of the recorded episodes (positions in map units, ``[0, 1]^2``; with several evaders, of
    each evader's position from its one-evader view, over the steps it is in the game).

    :param model: the policy (SB3 ``predict``).
    :param filt: the filter (``filt(obs) -> Mixture``), e.g. the features extractor's.
    :param n_episodes: number of episodes.
    :param seed: seed of the first episode.
    :param env_kwargs: env arguments.
    :param batch: episodes run side by side.
    :return: per-episode metrics and the mean log-likelihood.
    """
    from fugitive_escape.config import FugitiveConfig
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.filters import log_likelihood

    device = model.device
    map_size = float(filt.layout.map_size)
    layout = ObservationLayout.for_config(FugitiveConfig.from_kwargs(**(env_kwargs or {})))
    total = {"ll": 0.0, "n": 0}

    def add(x: np.ndarray, positions: np.ndarray) -> None:
        with th.no_grad():
            mixture = filt(th.as_tensor(x, dtype=th.float32, device=device))
            ll = log_likelihood(mixture, th.as_tensor(positions, dtype=th.float32, device=device))
        total["ll"] += float(ll.sum())
        total["n"] += len(ll)

    def score(obs: np.ndarray, infos: list[dict]) -> None:
        positions = np.stack([info["evader_position"] for info in infos]) / map_size
        if positions.ndim == 2:
            add(obs, positions)
            return
        # several evaders: each evader's view against its own position, while it is in the game
        playing = np.stack([info["evader_in_game"] for info in infos]).astype(bool)
        for e in range(layout.n_evaders):
            rows = playing[:, e]
            if rows.any():
                add(layout.single_evader_view(np.asarray(obs)[rows], e), positions[rows, e])

    episodes = evaluate_policy_episodes(
        model, n_episodes, seed, env_kwargs, batch=batch, progress=False, on_step=score
    )
    return episodes, total["ll"] / max(total["n"], 1)


class EpisodeLogCallback(BaseCallback):
    """Per finished training episode a line in ``progress_episodes.csv``; in TensorBoard,
    ``rollout/team_reward`` and ``rollout/detection_rate`` at the env step where episodes
    ended (the mean of the copies' episodes that ended at that step: one point per step).

    The team reward is the env's ``episode_metrics["reward"]``: the mean over the episode's
    steps of the team's summed reward.

    :param csv_path: the CSV file (appended to; a header when new).
    :param n_agents: agents per env copy (rows ``c * n_agents`` start each copy).
    :param start_episode: episodes already logged (a resumed run continues the count).
    """

    def __init__(self, csv_path: str | os.PathLike, n_agents: int, start_episode: int = 0) -> None:
        super().__init__()
        self.csv_path = Path(csv_path)
        self.n_agents = n_agents
        self.episode = start_episode
        self._file = None
        self._csv = None
        self._writer = None

    def _on_training_start(self) -> None:
        new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        self._file = self.csv_path.open("a", newline="")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(EPISODE_CSV_FIELDS)
        self._writer = tensorboard_writer(self.logger)

    def _on_step(self) -> bool:
        dones, infos = self.locals["dones"], self.locals["infos"]
        ended = [
            self._log(infos[row]["episode_metrics"])
            for row in range(0, len(dones), self.n_agents)
            if dones[row] and "episode_metrics" in infos[row]
        ]
        if ended and self._writer is not None:
            steps = env_steps_of(self.model)
            self._writer.add_scalar("rollout/team_reward", float(np.mean([r for r, _ in ended])), steps)
            self._writer.add_scalar("rollout/detection_rate", float(np.mean([d for _, d in ended])), steps)
        return True

    def _log(self, m: dict[str, Any]) -> tuple[float, float]:
        """One finished episode: the CSV line and the stdout means; returns its team reward
        and detection rate."""
        self.episode += 1
        reward, detection = float(m["reward"]), float(m["detection_rate"])
        self.logger.record_mean("rollout/team_reward", reward, exclude=("tensorboard",))
        self.logger.record_mean("rollout/detection_rate", detection, exclude=("tensorboard",))
        self._csv.writerow(
            [
                self.episode,
                env_steps_of(self.model),
                f"{reward:.6g}",
                f"{detection:.6g}",
                f"{float(m['closest_distance']):.6g}",
                int(m["length"]),
                int(bool(m["reached_hideout"])),
            ]
        )
        self._file.flush()
        return reward, detection

    def _on_training_end(self) -> None:
        if self._writer is not None:
            self._writer.flush()
        if self._file is not None:
            self._file.close()
            self._file = None


class NoiseDecayCallback(BaseCallback):
    """Scale the exploration noise by a :class:`LinearSchedule` of training progress.

    The scale at progress ``p`` (0 at the start, 1 at the end of this run's total) is
    ``schedule(1 - min(1, p / decay_fraction))``: linear from ``schedule.start`` to
    ``schedule.end`` over the first ``decay_fraction`` of training, then constant. It is
    set at the start of training and of every rollout
    (:func:`~sb3_pmc.maddpg.noise.set_noise_scale`): the ``sigma`` of a Normal (or SB3
    Ornstein-Uhlenbeck) noise, the *output* scale of a
    :class:`~sb3_pmc.maddpg.noise.DiscreteOUActionNoise` (its process is left as it is), times
    each agent's multiplier in a :class:`~sb3_pmc.maddpg.noise.PerAgentActionNoise`.

    :param schedule: the noise scale schedule (``lin_<std>``).
    :param decay_fraction: share of training over which it decays.
    """

    def __init__(self, schedule: LinearSchedule, decay_fraction: float = 1.0) -> None:
        super().__init__()
        self.schedule = schedule
        self.decay_fraction = decay_fraction
        #: the scale last set
        self.scale = schedule(1.0)

    def _update(self) -> None:
        noise = self.model.action_noise
        if noise is None:
            return
        progress = 1.0 - self.model._current_progress_remaining
        self.scale = self.schedule(1.0 - min(1.0, progress / self.decay_fraction))
        set_noise_scale(noise, self.scale)

    def _on_training_start(self) -> None:
        self._update()

    def _on_rollout_start(self) -> None:
        self._update()

    def _on_step(self) -> bool:
        return True


class EnvStepProgressBarCallback(BaseCallback):
    """A tqdm bar over env steps, from where the run starts to ``total_env_steps``.

    :param total_env_steps: the run's target (a resumed run starts part-way).
    """

    def __init__(self, total_env_steps: int) -> None:
        super().__init__()
        self.total = total_env_steps
        self._bar: tqdm | None = None
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = env_steps_of(self.model)
        self._bar = tqdm(
            total=self.total, initial=self._last, unit="step", desc="env steps", dynamic_ncols=True
        )

    def _on_step(self) -> bool:
        steps = env_steps_of(self.model)
        self._bar.update(steps - self._last)
        self._last = steps
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
