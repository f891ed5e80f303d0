"""Evaluate search teams: ``python -m sb3_pmc.evaluate --teams heuristic eed random -n 50``.

Runs each team for ``n`` episodes on fixed evaluation seeds (``EVAL_SEED + i``, disjoint from
the dataset seeds 0-299 / 500-599 and from training seeds), the same seeds for every team,
through the SB3 VecEnv of :mod:`sb3_pmc.common.vec_env` and the team's SB3 ``predict`` — so a
scripted team and a learned one are evaluated by the same code. Reports the paper's
Table 3 columns (detection rate, closest distance, reward: mean +- std over episodes) plus
episode length and the fraction of episodes in which the evader reached a hideout, as a
table on the terminal and as JSON / CSV (``--out``). ``--render DIR`` saves a GIF of the
first evaluation episode of each team.

Teams see observations only. The one exception is a team that declares
``needs_true_state = True`` (the reference team ``oracle``,
:class:`sb3_pmc.teams.OracleTeam`): before each of its ``predict`` calls the harness calls
its ``observe_true_state`` with every copy's true evader position (``info["evader_position"]``
of the step that produced the observations), and its row carries ``"reference"`` (why it is
not a search team's row). Nothing else changes for any other team: it is called exactly as
before.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.metrics import METRIC_NAMES
from fugitive_escape.observation import ObservationLayout
from sb3_pmc.common.report import markdown_table, pm, provenance_lines
from sb3_pmc.common.vec_env import make_parallel_vec_env
from sb3_pmc.teams import (
    ORACLE_LABEL,
    TEAM_NAMES,
    EvaderSplitTeam,
    FilterGuidedTeam,
    OracleTeam,
    dict_policy,
    make_team,
)

EVAL_SEED = 100_000
LABELS = {"heuristic": "Heuristic", "eed": "EED", "random": "Random"}
#: the spec of the reference team told the evader's true position (not observation-only)
ORACLE_SPEC = "oracle"
#: what a reference row's ``"reference"`` says (tables print it under the rows)
REFERENCE_NOTE = (
    "not observation-only, its searchers are told the evader's true position (the env's "
    "infos) and drive there at full speed, routed as PMC(Heu)+Highest-Prob routes its target: "
    "a reference for the headroom, not a search team"
)


def needs_true_state(policy) -> bool:
    """Whether ``policy`` asks for the evader's true position (``needs_true_state = True``,
    e.g. the oracle): the harness then calls its ``observe_true_state`` before every
    ``predict``. False for every observation-only team and every SB3 model.

    :param policy: a team or model.
    """
    return getattr(policy, "needs_true_state", False) is True


def _true_positions(infos: Sequence[dict], n_agents: int) -> tuple[np.ndarray, ...]:
    """The arguments of ``observe_true_state`` from one info dict per row (each copy's first):
    ``((n_copies, 2),)`` true evader positions, or with several evaders
    ``((n_copies, E, 2), (n_copies, E))``, their positions and which are still in the game."""
    firsts = [infos[r] for r in range(0, len(infos), n_agents)]
    positions = np.stack([np.asarray(i["evader_position"], dtype=np.float64) for i in firsts])
    if "evader_in_game" not in firsts[0]:
        return (positions,)
    return positions, np.stack([np.asarray(i["evader_in_game"], dtype=bool) for i in firsts])


def evaluate_policy_episodes(
    policy,
    n_episodes: int,
    seed: int = EVAL_SEED,
    env_kwargs: dict[str, Any] | None = None,
    batch: int = 10,
    progress: bool = True,
    desc: str = "evaluate",
    on_step: Callable[[np.ndarray, list[dict]], None] | None = None,
) -> list[dict[str, Any]]:
    """Per-episode metrics of ``policy`` on episodes seeded ``seed .. seed + n - 1``.

    Episodes run ``batch`` at a time as the copies of one VecEnv (copy ``c`` seeded
    ``seed + start + c``); each copy's first episode is the one recorded.

    :param policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``.
    :param n_episodes: number of episodes.
    :param seed: seed of the first episode.
    :param env_kwargs: env arguments.
    :param batch: episodes run side by side.
    :param progress: show a progress bar.
    :param desc: progress-bar label.
    :param on_step: called with the observations ``(R, D)`` and infos of the rows still in
        their recorded episode, after the reset and after every step (a row that ends gives
        its terminal observation): how a caller scores something on the visited states
        (the training callback's filter log-likelihood).
    """
    results: list[dict[str, Any]] = []
    # closed on the way out of an interrupt too, before the command's last line
    with tqdm(total=n_episodes, desc=desc, unit="episode", disable=not progress) as bar:
        for start in range(0, n_episodes, batch):
            copies = min(batch, n_episodes - start)
            venv = make_parallel_vec_env(n_copies=copies, env_kwargs=env_kwargs, seed=seed + start)
            if hasattr(policy, "seed_copies"):  # scripted teams: randomness tied to the episode
                policy.seed_copies([seed + start + c for c in range(copies)])
            try:
                results.extend(_first_episodes(policy, venv, copies, seed + start, bar, on_step))
            finally:
                venv.close()
    return results


def _first_episodes(policy, venv, copies: int, seed: int, bar, on_step=None) -> list[dict[str, Any]]:
    n_agents = venv.n_agents
    obs = venv.reset()
    if on_step is not None:
        on_step(obs, list(venv.reset_infos))
    truth = needs_true_state(policy)  # only a team that asks sees the hidden state
    if truth:
        true_positions = _true_positions(venv.reset_infos, n_agents)
    state = None
    episode_start = np.ones(venv.num_envs, dtype=bool)
    done_metrics: list[dict | None] = [None] * copies
    while any(m is None for m in done_metrics):
        live = np.repeat([m is None for m in done_metrics], n_agents)
        if truth:
            policy.observe_true_state(*true_positions)
        actions, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        obs, _, dones, infos = venv.step(actions)
        episode_start = dones
        if truth:  # a copy that ended observes its next episode's start (its reset infos)
            now = [venv.reset_infos[i] if dones[i] else infos[i] for i in range(len(infos))]
            true_positions = _true_positions(now, n_agents)
        if on_step is not None:
            rows = np.flatnonzero(live)
            seen = [infos[i]["terminal_observation"] if dones[i] else obs[i] for i in rows]
            on_step(np.stack(seen), [infos[i] for i in rows])
        for c in range(copies):
            row = c * n_agents
            if done_metrics[c] is None and dones[row]:
                done_metrics[c] = dict(infos[row]["episode_metrics"], seed=seed + c)
                bar.update(1)
    return done_metrics  # type: ignore[return-value]


def summarise(episodes: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Mean and standard deviation over episodes of every metric."""
    out: dict[str, float] = {"episodes": len(episodes)}
    for name in METRIC_NAMES:
        values = np.array([float(e[name]) for e in episodes])
        out[f"{name}_mean"] = float(values.mean())
        out[f"{name}_std"] = float(values.std())
    return out


FILTER_MODES = {"highest-prob": ("highest_prob", "Highest-Prob"), "filter-search": ("search", "Search")}
#: scripted variants of PMC+Highest-Prob (departures, issue 23 item 6; evaluation specs only,
#: not warm-up teams): spec prefix -> (label suffix, FilterGuidedTeam options)
FILTER_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # helicopter + 2 parties to the heaviest Gaussian, the other parties to the 2nd and 3rd
    "highest-prob-spread": ("Highest-Prob+Spread(3)", {"mode": "highest_prob", "spread_k": 3}),
    "highest-prob-spread2": ("Highest-Prob+Spread(2)", {"mode": "highest_prob", "spread_k": 2}),
    # within 150 cells of its target a searcher moves at most 20 cells a step (a party's top
    # speed: in effect the helicopter approaches slowly)
    "highest-prob-slow": (
        "Highest-Prob+Slow(150c,20)",
        {"mode": "highest_prob", "slow_radius": 150.0, "slow_speed": 20.0},
    ),
    # straight at the heaviest Gaussian, as the extractor's prior_action (what residual
    # actors start from): no detour around mountains
    "highest-prob-straight": ("Highest-Prob+Straight", {"mode": "highest_prob", "straight": True}),
}
POLICY_TAGS = {"heuristic": "Heu", "random": "Random"}


def model_label(model) -> str:
    """The paper's row label of a trained MADDPG model, from its features extractor:
    ``BaseObs+MADDPG``, ``Detections+MADDPG`` or e.g. ``PMC(Heu)+MADDPG`` (the filter's
    architecture, and the dataset it was fitted on from its checkpoint's file name,
    ``{arch}_{policy}.pt`` as ``fit_filter`` writes them); the extractor's lead options
    add ``+LastDet`` (last detection appended) and ``@<U>c`` (offsets in units of U cells),
    a prior action ``+Residual(Highest-Prob)`` (residual actors on that rule; bounded ones,
    ``residual_scale`` below 1, ``+BoundedResidual(Highest-Prob)``)."""
    kwargs = model.policy_kwargs.get("features_extractor_kwargs") or {}
    variant = kwargs.get("variant", "base")
    if variant == "base":
        return "BaseObs+MADDPG"
    if variant == "detections":
        return "Detections+MADDPG"
    arch = str((kwargs.get("filter_spec") or {}).get("arch", "filter"))
    stem = Path(str(kwargs.get("filter_checkpoint") or "")).stem
    policy = stem[len(arch) + 1 :] if stem.startswith(f"{arch}_") else ""
    tag = f"({POLICY_TAGS.get(policy, policy)})" if policy else ""
    # the lead options (departures) get their own label: "PMC(Heu)+LastDet@50c+MADDPG"
    if kwargs.get("append_last_detection"):
        tag += "+LastDet"
    if kwargs.get("offset_unit") is not None:
        tag += f"@{float(kwargs['offset_unit']):g}c"
        if kwargs.get("offset_squash") == "radial":
            tag += "r"  # "@50cr": offsets squashed by length, direction kept
    if kwargs.get("prior_action") == "top_gaussian":
        bounded = float(model.policy_kwargs.get("residual_scale", 1.0)) < 1.0
        tag += "+BoundedResidual(Highest-Prob)" if bounded else "+Residual(Highest-Prob)"
    return f"{arch.upper()}{tag}+MADDPG"


def filter_guided_team(
    config: FugitiveConfig, seed: int | None = None, filter_checkpoint: str | None = None, **options: Any
) -> FilterGuidedTeam:
    """A :class:`~sb3_pmc.teams.FilterGuidedTeam` driven by the filter in ``filter_checkpoint``
    (loaded for the env's observation layout: another layout is refused).

    :param config: the env's configuration.
    :param seed: the team's seed.
    :param filter_checkpoint: a ``detections`` filter checkpoint (PMC or FC).
    :param options: the team's other arguments (``mode``, ``spread_k`` ...).
    :raises ValueError: no checkpoint, or a bad option.
    :raises sb3_pmc.filters.FilterCheckpointError: an unreadable checkpoint or another layout.
    """
    from sb3_pmc.filters import load_filter

    if filter_checkpoint is None:
        raise ValueError("a filter-guided team needs filter_checkpoint (a PMC or FC checkpoint)")
    layout = ObservationLayout.for_config(config).single_evader_layout()  # a filter reads one evader
    loaded = load_filter(filter_checkpoint, expected_layout=layout)
    if config.n_evaders > 1:  # one copy per evader, the searchers split among them
        return EvaderSplitTeam(
            config,
            seed,
            lambda one, s: FilterGuidedTeam(
                one, s, filter=loaded, filter_checkpoint=filter_checkpoint, **options
            ),
        )
    return FilterGuidedTeam(config, seed, filter=loaded, filter_checkpoint=filter_checkpoint, **options)


def resolve_team(spec: str, config: FugitiveConfig, seed: int, *, allow_env_mismatch: bool = False):
    """``(label, team)`` from a spec: a scripted team name (``heuristic``, ``eed``,
    ``random``); ``highest-prob:CKPT`` / ``filter-search:CKPT`` for a filter-guided team
    (labelled like the paper, e.g. ``PMC(Heu)+Highest-Prob``), or one of its scripted
    variants :data:`FILTER_VARIANTS` (``highest-prob-spread:CKPT``, ``highest-prob-spread2:CKPT``,
    ``highest-prob-slow:CKPT``);
    ``MODEL.zip@CKPT`` for that model with the filter checkpoint CKPT in place of its own
    (:func:`with_filter`); ``oracle`` for the reference team told the evader's true position (:class:`sb3_pmc.teams.OracleTeam`, labelled
    :data:`sb3_pmc.teams.ORACLE_LABEL`: not observation-only); or the path of a trained
    MADDPG / MATD3 model (``.zip``, loaded with ``MADDPG.load``, labelled by
    :func:`model_label`). ``LABEL=SPEC`` sets the row's label.

    A model trained under other values of the env kwargs that define what its observations
    mean (:data:`sb3_pmc.common.env_match.LAYOUT_KWARGS`) is refused, unless
    ``allow_env_mismatch``.

    :param allow_env_mismatch: evaluate a model under such other values anyway
        (``--allow-env-mismatch``).
    :raises ValueError: an unknown spec, or a model that does not fit the env
        (:class:`~sb3_pmc.common.env_match.EnvMismatchError`: trained under other env kwargs).
    :raises FileNotFoundError: a model path that does not exist.
    """
    label, eq, rest = spec.partition("=")
    if eq and label and not Path(spec).exists():  # a path may hold "=" itself
        return label, resolve_team(rest, config, seed, allow_env_mismatch=allow_env_mismatch)[1]
    if spec in TEAM_NAMES:
        return LABELS.get(spec, spec), make_team(spec, config, seed=seed)
    if spec == ORACLE_SPEC:
        if config.n_evaders > 1:
            return ORACLE_LABEL, EvaderSplitTeam(config, seed, lambda one, s: OracleTeam(one, seed=s))
        return ORACLE_LABEL, OracleTeam(config, seed=seed)
    mode, sep, path = spec.partition(":")
    if sep and (mode in FILTER_MODES or mode in FILTER_VARIANTS) and path.endswith(".zip"):
        raise ValueError(
            f"{spec!r}: {mode}: takes a filter checkpoint (.pt, e.g. {mode}:pretrained/pmc_heuristic.pt), "
            f"not the model zip {path}; a model zip is a team spec of its own: --teams {path}"
        )
    if spec.endswith(".zip"):
        return _load_model_team(spec, config, allow_env_mismatch)
    model_path, at, checkpoint = spec.rpartition("@")
    if at and model_path.endswith(".zip") and not Path(spec).exists():
        label, model = _load_model_team(model_path, config, allow_env_mismatch)
        return f"{label} [filter {Path(checkpoint).name}]", with_filter(model, checkpoint, config)
    if sep and mode in FILTER_MODES:
        team = filter_guided_team(config, seed, filter_checkpoint=path, mode=FILTER_MODES[mode][0])
        policy = team.filter.dataset_metadata.get("policy", "")
        label = f"{team.filter.arch.upper()}({POLICY_TAGS.get(policy, policy)})+{FILTER_MODES[mode][1]}"
        return label, team
    if sep and mode in FILTER_VARIANTS:
        suffix, options = FILTER_VARIANTS[mode]
        team = filter_guided_team(config, seed, filter_checkpoint=path, **options)
        policy = team.filter.dataset_metadata.get("policy", "")
        return f"{team.filter.arch.upper()}({POLICY_TAGS.get(policy, policy)})+{suffix}", team
    raise ValueError(
        f"unknown team {spec!r}; scripted teams: {', '.join(TEAM_NAMES)}, "
        f"{' / '.join(m + ':CHECKPOINT' for m in (*FILTER_MODES, *FILTER_VARIANTS))}, {ORACLE_SPEC} "
        "(told the evader's true position), or a model PATH.zip"
    )


def with_filter(model, checkpoint: str, config: FugitiveConfig):
    """``model`` with the filter checkpoint ``checkpoint`` read by every features extractor
    of its policy in place of its own (the networks stay; the features keep their meaning).

    :raises ValueError: a model without a filter, or a checkpoint of another layout or
        mixture size (named).
    :raises FileNotFoundError: no checkpoint there.
    """
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.filters import load_filter

    if not Path(checkpoint).is_file():
        raise FileNotFoundError(f"no filter checkpoint at {checkpoint}")
    extractors = [m for m in model.policy.modules() if hasattr(m, "replace_filter")]
    if not extractors:
        raise ValueError(f"{checkpoint}: the model reads no filter (its observation variant has none)")
    layout = ObservationLayout.for_config(config)
    new = load_filter(
        checkpoint, expected_layout=layout.single_evader_layout() if layout.n_evaders > 1 else layout
    )
    for extractor in extractors:
        extractor.replace_filter(new)
    return model


def _load_model_team(path: str, config: FugitiveConfig, allow_env_mismatch: bool = False):
    """A saved MADDPG model as a team, checked against the env's kwargs and observation layout.

    Loaded with :func:`sb3_pmc.maddpg.safe_load.load_maddpg`: no code from the file runs, and a file
    listed in its folder's ``model_card.json`` must have the sha256 recorded there. A model
    trained under other env kwargs that define what an observation means is refused
    (:func:`sb3_pmc.common.env_match.check_env_kwargs`) unless ``allow_env_mismatch``.
    """
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.common.env_match import check_env_kwargs, plain_env_kwargs, trained_env_kwargs
    from sb3_pmc.maddpg.safe_load import load_maddpg

    if not Path(path).is_file():
        raise FileNotFoundError(f"no model at {path}")
    model = load_maddpg(path, device="cpu")
    check_env_kwargs(
        trained_env_kwargs(model), plain_env_kwargs(config), path, allow_env_mismatch=allow_env_mismatch
    )
    layout = ObservationLayout.for_config(config)
    if model.observation_space.shape != (layout.size,):
        raise ValueError(
            f"the model {path} observes {model.observation_space.shape[0]} numbers per searcher, "
            f"this env's layout {layout.version} has {layout.size}: trained on another env configuration"
        )
    return model_label(model), model


def reference_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown lines under a table that name its reference rows (those with ``"reference"``:
    not observation-only) and say why; none when it has none.

    :param rows: the table's rows (``"team"``, optionally ``"reference"``).
    """
    marked = [r for r in rows if r.get("reference")]
    if not marked:
        return []
    return ["", *(f"Reference row {r['team']}: {r['reference']}." for r in marked)]


def format_table(rows: list[dict[str, Any]]) -> str:
    """The terminal table (mean +- std), one line per team, in the order given; the team
    column is as wide as the longest label (at least 28 characters)."""
    width = max([28, *(len(r["team"]) + 2 for r in rows)])
    head = f"{'team':<{width}}{'detect. rate':>16}{'closest dist.':>16}{'reward':>16}{'length':>14}{'hideout':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        s = r["summary"]
        lines.append(
            f"{r['team']:<{width}}"
            f"{s['detection_rate_mean']:>9.3f} ±{s['detection_rate_std']:.3f}"
            f"{s['closest_distance_mean']:>9.3f} ±{s['closest_distance_std']:.3f}"
            f"{s['reward_mean']:>9.3f} ±{s['reward_std']:.3f}"
            f"{s['length_mean']:>8.0f} ±{s['length_std']:<4.0f}"
            f"{s['reached_hideout_mean']:>8.0%}"
        )
    return "\n".join(lines)


def to_csv(rows: list[dict[str, Any]]) -> str:
    """One CSV line per team with every summary column."""
    buf = io.StringIO()
    fields = ["team", "episodes"] + [f"{m}_{s}" for m in METRIC_NAMES for s in ("mean", "std")]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({"team": r["team"], **{k: r["summary"][k] for k in fields[1:]}})
    return buf.getvalue()


def evaluate_teams(
    specs: Sequence[str],
    n_episodes: int = 50,
    seed: int = EVAL_SEED,
    env_kwargs: dict[str, Any] | None = None,
    team_seed: int = 0,
    batch: int = 10,
    render_dir: str | Path | None = None,
    progress: bool = True,
    *,
    allow_env_mismatch: bool = False,
) -> list[dict[str, Any]]:
    """Evaluate every team on the same seeds; one row each, in the order given.

    :param specs: team names.
    :param n_episodes: episodes per team.
    :param seed: first evaluation seed.
    :param env_kwargs: env arguments.
    :param team_seed: seed of the teams' own randomness.
    :param batch: episodes run side by side.
    :param render_dir: if given, save a GIF of the first episode of each team there.
    :param progress: show progress bars.
    :param allow_env_mismatch: evaluate a model trained under other values of the kwargs
        that define what an observation means (:func:`resolve_team`).
    """
    config = FugitiveConfig.from_kwargs(**(env_kwargs or {}))
    rows: list[dict[str, Any]] = []
    try:
        for spec in specs:
            label, team = resolve_team(spec, config, team_seed, allow_env_mismatch=allow_env_mismatch)
            episodes = evaluate_policy_episodes(team, n_episodes, seed, env_kwargs, batch, progress, label)
            row = {"team": label, "spec": spec, "summary": summarise(episodes), "episodes": episodes}
            if needs_true_state(team):  # only its row: every other row is as it was
                row["reference"] = REFERENCE_NOTE
            if render_dir is not None:
                row["gif"] = str(
                    render_first_episode(
                        spec, config, env_kwargs or {}, seed, team_seed, render_dir, allow_env_mismatch
                    )
                )
            rows.append(row)
    except KeyboardInterrupt:
        raise EvaluationInterrupted(rows) from None
    return rows


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`evaluate_teams`; ``rows`` holds the teams finished before it."""

    def __init__(self, rows: list[dict[str, Any]]) -> None:
        super().__init__(f"interrupted after {len(rows)} finished team(s)")
        self.rows = rows


def team_labels(
    specs: Sequence[str], config: FugitiveConfig, seed: int = 0, *, allow_env_mismatch: bool = False
) -> list[str]:
    """The row label of every spec (each team built once, so a bad spec fails here, before
    any episode runs).

    :param specs: team specs (:func:`resolve_team`).
    :param config: the env configuration the teams are built for.
    :param seed: the teams' seed.
    :param allow_env_mismatch: build a model trained under other values of the kwargs that
        define what an observation means (:func:`resolve_team`).
    :raises ValueError: a spec :func:`resolve_team` refuses, or two specs with the same label
        (their rows could not be told apart).
    """
    labels: dict[str, str] = {}
    for spec in specs:
        label = resolve_team(spec, config, seed, allow_env_mismatch=allow_env_mismatch)[0]
        if label in labels:
            raise ValueError(
                f"the teams {labels[label]!r} and {spec!r} are both labelled {label!r}; "
                "name one with LABEL=SPEC"
            )
        labels[label] = spec
    return list(labels)


def render_first_episode(
    spec, config, env_kwargs, seed, team_seed, out_dir, allow_env_mismatch: bool = False
) -> Path:
    """A GIF of episode ``seed``: the same episode as the first of the table."""
    import fugitive_escape
    from fugitive_escape.render import record_episode

    _, team = resolve_team(spec, config, team_seed, allow_env_mismatch=allow_env_mismatch)
    if hasattr(team, "seed_copies"):
        team.seed_copies([seed])
    env = fugitive_escape.parallel_env(render_mode="rgb_array", **env_kwargs)
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", spec)  # a spec may hold a checkpoint path
    path = Path(out_dir) / f"{safe}_seed{seed}.gif"
    record_episode(env, dict_policy(team, env.possible_agents), path, seed=seed, every=2)
    return path


def to_markdown(rows: list[dict[str, Any]], prov: dict[str, str], note: str | None = None) -> str:
    """A markdown table (mean ± std over episodes) with where it came from
    (:func:`sb3_pmc.paper.table3_comparison.to_markdown` adds the paper's Table 3 numbers).

    :param rows: :func:`evaluate_teams`'s rows.
    :param prov: the provenance of the run.
    :param note: a line under the provenance (e.g. that the run was interrupted).
    """
    header = ("team", "episodes", "detection rate", "closest distance", "reward", "length", "reached hideout")
    table = [
        (
            r["team"],
            s["episodes"],
            pm(s["detection_rate_mean"], s["detection_rate_std"]),
            pm(s["closest_distance_mean"], s["closest_distance_std"]),
            pm(s["reward_mean"], s["reward_std"]),
            pm(s["length_mean"], s["length_std"], digits=0),
            f"{s['reached_hideout_mean']:.0%}",
        )
        for r in rows
        for s in (r["summary"],)
    ]
    lines = [
        *provenance_lines(prov),
        "",
        *([f"**{note}**", ""] if note else []),
        *markdown_table(header, table),
    ]
    lines += reference_lines(rows)
    return "\n".join(lines) + "\n"
