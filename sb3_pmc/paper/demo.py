"""The README's main job: the shipped learned team against Heuristic and EED.

``python -m sb3_pmc.demo`` (``make demo``) loads the pretrained agent from ``pretrained/`` (the
best row of Table 3, PMC(Heu)+LastDet@50c+Residual(Highest-Prob)+MADDPG; the paper's
PMC(Heu)+MADDPG is ``pretrained/paper/``, ``--model pretrained/paper/FugitiveEscape-v0.zip``)
with :func:`sb3_pmc.maddpg.safe_load.load_maddpg` (no code from the zip runs; the zip and the filter
must have the sha256 that ``pretrained/model_card.json`` records), evaluates it and the scripted Heuristic and EED teams on the same
``-n`` evaluation episodes (the first of Table 3's seeds, 100000 +), prints the table and
writes into ``--out``: ``table.md`` (with the paper's numbers), ``bars.png`` (detection
rate, closest distance, reward with error bars) and ``replay.gif`` + ``replay_strip.png``
(Heuristic and the pretrained team side by side on the first episode, with the PMC
filter's Gaussians drawn on the map). About 10 seconds on 2 cores with the default 5 episodes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sb3_pmc.evaluation.evaluation import EVAL_SEED, evaluate_teams, resolve_team
from sb3_pmc.paper.table3_comparison import to_markdown

PRETRAINED = Path(__file__).resolve().parents[2] / "pretrained"  # the repository's
DEFAULT_MODEL = PRETRAINED / "FugitiveEscape-v0.zip"
DEFAULT_FILTER = PRETRAINED / "pmc_heuristic.pt"


def run_demo(
    out: str | Path = "demo_output",
    episodes: int = 5,
    model: str | Path = DEFAULT_MODEL,
    teams: tuple[str, ...] = ("heuristic", "eed"),
    filter_checkpoint: str | Path | None = DEFAULT_FILTER,
    replay_steps: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate the model and the scripted teams; write the table, bar chart and replay.

    :param out: output folder.
    :param episodes: evaluation episodes per team (seeds 100000 ..).
    :param model: the trained MADDPG model (``.zip``).
    :param teams: the scripted teams it is compared with (``sb3_pmc.evaluate`` specs).
    :param filter_checkpoint: filter whose Gaussians are drawn in the replay (``None``: none).
    :param replay_steps: cut the replay after this many steps (``None``: the whole episode).
    :param progress: progress bars.
    :return: ``{"rows": [...], "table": Path, "bars": Path, "gif": Path, "strip": Path}``.
    :raises FileNotFoundError: the model is not there.
    :raises sb3_pmc.maddpg.safe_load.ShippedFileMismatch: the model or filter is not the file its
        folder's model card lists (a ``ValueError``).
    :raises sb3_pmc.maddpg.safe_load.UnsafeModelError: a model field that could only be had by
        unpickling (a ``ValueError``).
    """
    from fugitive_escape.config import FugitiveConfig
    from sb3_pmc.common.provenance import provenance, write_text
    from sb3_pmc.maddpg.safe_load import verify_shipped
    from sb3_pmc.paper import figures
    from sb3_pmc.paper.numbers import TABLE3

    model = Path(model)
    if not model.is_file():
        raise FileNotFoundError(
            f"no pretrained model at {model} (python -m sb3_pmc.reproduce --ship pretrained)"
        )
    ckpt = filter_checkpoint if filter_checkpoint and Path(filter_checkpoint).is_file() else None
    # before any work: the model is checked again as it is loaded (safe_load.load_maddpg)
    for shipped in (model, ckpt):
        if shipped is not None:
            verify_shipped(shipped)
    out = Path(out)
    rows = evaluate_teams([str(model), *teams], episodes, progress=progress)
    table = write_text(out / "table.md", to_markdown(rows, provenance()))
    bars = figures.metric_bars(rows, out / "bars.png", paper=TABLE3)
    config = FugitiveConfig.from_kwargs()
    label, agent = resolve_team(str(model), config, 0)
    scripted_label, scripted = resolve_team(teams[0], config, 0)
    gif, strip = figures.side_by_side_replay(
        [(scripted_label, scripted), (label, agent)],
        EVAL_SEED,
        out / "replay.gif",
        out / "replay_strip.png",
        filter_checkpoint=ckpt,
        max_steps=replay_steps,
    )
    return {"rows": rows, "table": table, "bars": bars, "gif": gif, "strip": strip}
