"""The paper's figures as image files, written atomically.

- :func:`training_curves` (the paper's training-curve figure): per row (a team, e.g.
  ``PMC(Heu)+MADDPG``) the team reward of each training episode, smoothed per seed by a
  rolling mean, then averaged over the seeds with a min..max band; a second panel shows the
  detection rate the same way. Read from the ``progress_episodes.csv`` files that
  :mod:`sb3_pmc.zoo.experiment` writes, one per training seed.
- :func:`learning_curves_figure` (the learning ablation): validation detection rate against
  env steps of several training configurations, mean and min..max band over seeds.
- :func:`dt_split_figure` (Tables 1-2 split by time since the last detection): LL and ADE
  of every filter per bin of steps since the team's last detection, one column per dataset.
- :func:`metric_bars` (Table 3 as a figure): detection rate, closest distance and reward
  of each evaluated team as bars with their standard deviation, learning teams
  (``...+MADDPG``) coloured apart from the scripted ones, optionally with the paper's
  published means as black hollow markers.
- :func:`side_by_side_replay` (the qualitative comparison): the same episode (one env
  seed) played by several teams, as an animated GIF with one panel per team and a PNG strip
  of a few moments of it (one row per team), optionally with a learned filter's Gaussian
  mixture over the evader's position drawn on every panel, and a legend of the marks in a
  band below the panels (:func:`fugitive_escape.render.with_legend`);
  :func:`replay_images` gives the same images without writing them.

Plots are drawn with matplotlib's Agg canvas on :class:`matplotlib.figure.Figure` objects
(no pyplot, so no global figure registry or GUI backend is touched); matplotlib is imported
only by the functions that plot, so the replay needs Pillow only.
"""

from __future__ import annotations

import csv
import io
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from sb3_pmc.common.provenance import atomic_write_bytes

DPI = 150
#: Pixels between the panels of a replay GIF frame and between the cells of a strip.
GAP = 4
_GAP_COLOR = (255, 255, 255)
_CAPTION_BG = (28, 28, 28)
_CAPTION_FG = (255, 255, 255)
_CAPTION_DETECTED = (255, 225, 0)
_CAPTION_MUTED = (170, 170, 170)
_LEARNING_COLOR = "#1f77b4"
_SCRIPTED_COLOR = "#a0a0a0"


# -- matplotlib helpers --------------------------------------------------------------------
def _figure(figsize: tuple[float, float]) -> Any:
    """A figure on an Agg canvas (the "Agg" backend without pyplot's global state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save_figure(fig: Any, path: str | Path, dpi: int) -> Path:
    """Render ``fig`` to PNG bytes, write them atomically and release the figure."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        fig.clear()  # a Figure without pyplot is freed with its last reference
    return atomic_write_bytes(path, buf.getvalue())


# -- heat maps -------------------------------------------------------------------------------
def heat_map(
    values: np.ndarray,
    rows: Sequence[str],
    columns: Sequence[str],
    path: str | Path,
    title: str = "",
    *,
    blank_label: str = "",
    dpi: int = DPI,
) -> Path:
    """A ``(rows, columns)`` matrix of rates in [0, 1] as an annotated heat map (PNG).

    :param values: the matrix (NaN: an empty cell, drawn blank).
    :param rows: a label per row.
    :param columns: a label per column.
    :param blank_label: written in every empty cell (e.g. ``"refused"``).
    """
    values = np.asarray(values, dtype=float)
    if values.shape != (len(rows), len(columns)):
        raise ValueError(f"values have shape {values.shape}, not ({len(rows)}, {len(columns)})")
    fig = _figure((1.2 + 0.95 * len(columns), 1.3 + 0.55 * len(rows)))
    ax = fig.add_subplot()
    im = ax.imshow(np.ma.masked_invalid(values), cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    ax.set_xticks(range(len(columns)), labels=list(columns), rotation=35, ha="right")
    ax.set_yticks(range(len(rows)), labels=list(rows))
    for i in range(len(rows)):
        for j in range(len(columns)):
            if np.isfinite(values[i, j]):
                ink = "black" if values[i, j] > 0.6 else "white"
                ax.text(j, i, f"{values[i, j]:.2f}", ha="center", va="center", color=ink, fontsize=8)
            elif blank_label:
                ax.text(j, i, blank_label, ha="center", va="center", color="0.35", fontsize=7, style="italic")
    fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02)
    if title:
        ax.set_title(title, fontsize=10)
    return _save_figure(fig, path, dpi)


# -- training curves -----------------------------------------------------------------------
_READ_COLUMNS = ("team_reward", "detection_rate", "length")
_CURVE_COLUMNS = ("total_reward", "detection_rate")  # the two panels


def read_progress(path: str | Path) -> dict[str, np.ndarray]:
    """The per-episode columns of one ``progress_episodes.csv``.

    :param path: the CSV file (header ``episode,env_steps,team_reward,detection_rate,...``).
    :return: ``{"team_reward": (n,), "detection_rate": (n,), "length": (n,),
        "total_reward": (n,)}`` float arrays (``total_reward`` = the per-step team reward
        times the episode length: the episode's total team reward, the paper's curve);
        ``n = 0`` for a file with a header only or no bytes at all.
    :raises ValueError: a missing column or a value that is not a number.
    """
    path = Path(path)
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None:  # zero bytes
            return {c: np.zeros(0) for c in (*_READ_COLUMNS, "total_reward")}
        missing = [c for c in _READ_COLUMNS if c not in reader.fieldnames]
        if missing:
            raise ValueError(
                f"{path}: no column {', '.join(missing)} (header: {','.join(reader.fieldnames)})"
            )
        values: dict[str, list[float]] = {c: [] for c in _READ_COLUMNS}
        for line, row in enumerate(reader, start=2):
            try:
                for c in _READ_COLUMNS:
                    values[c].append(float(row[c]))
            except (TypeError, ValueError):
                raise ValueError(f"{path}, line {line}: not a number in {row!r}") from None
    out = {c: np.asarray(v, dtype=np.float64) for c, v in values.items()}
    out["total_reward"] = out["team_reward"] * out["length"]
    return out


def rolling_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start), same length as ``x``.

    :param x: ``(n,)`` values.
    :param window: number of values averaged (>= 1).
    """
    x = np.asarray(x, dtype=np.float64)
    csum = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def training_curves(
    runs: Mapping[str, Sequence[str | Path | Mapping[str, Sequence[float]]]],
    path: str | Path,
    window: int = 20,
    *,
    dpi: int = DPI,
) -> Path:
    """Team reward and detection rate against training episode, one line per row.

    Each seed's series is smoothed by a trailing rolling mean; the seeds of a row are cut to
    the shortest one and drawn as their mean with a min..max band across seeds.

    :param runs: row label (e.g. ``"PMC(Heu)+MADDPG"``) -> the ``progress_episodes.csv``
        files of its training seeds, or their columns as :func:`read_progress` returns them
        (what a Table 3 run record keeps). ``team_reward`` there is the episode's Table-3
        reward (per step, summed over the searchers).
    :param path: the PNG to write.
    :param window: rolling-mean window, in episodes.
    :param dpi: resolution of the PNG.
    :return: ``path``.
    :raises ValueError: ``window < 1``, a malformed CSV, or no row with any data (the
        message names every file).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    series: dict[str, dict[str, np.ndarray]] = {}  # label -> column -> (seeds, n)
    n_seeds: dict[str, int] = {}
    for label, files in runs.items():
        loaded = _load_curves(label, files)
        if not loaded:
            warnings.warn(f"training curves: row {label!r} has no data; left out", stacklevel=2)
            continue
        n = min(len(d["total_reward"]) for d in loaded)  # the episodes every seed reached
        series[label] = {
            c: np.stack([rolling_mean(d[c][:n], window) for d in loaded]) for c in _CURVE_COLUMNS
        }
        n_seeds[label] = len(loaded)
    if not series:
        names = [str(f) for files in runs.values() for f in files]
        raise ValueError(f"training curves: nothing to plot; every file is empty or missing: {names}")
    return _plot_training_curves(series, n_seeds, window, path, dpi)


def _load_curves(
    label: str, files: Sequence[str | Path | Mapping[str, Sequence[float]]]
) -> list[dict[str, np.ndarray]]:
    """The curve columns of a row's seeds; a missing or empty file is left out with a warning."""
    loaded = []
    for f in files:
        if isinstance(f, Mapping):
            data = {c: np.asarray(f[c], dtype=float) for c in _CURVE_COLUMNS}
        elif not Path(f).exists():
            warnings.warn(f"{label}: {f} does not exist; left out", stacklevel=3)
            continue
        else:
            data = read_progress(f)
        if len(data["total_reward"]) == 0:
            warnings.warn(f"{label}: {f} has no episodes; left out", stacklevel=3)
            continue
        loaded.append(data)
    return loaded


def _plot_training_curves(
    series: dict[str, dict[str, np.ndarray]], n_seeds: dict[str, int], window: int, path: str | Path, dpi: int
) -> Path:
    """The two panels of :func:`training_curves` from the smoothed series, written to ``path``."""
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    fig = _figure((12.0, 4.5))
    axes = fig.subplots(1, 2)
    ylabels = {
        "total_reward": f"total team reward per episode (rolling mean of {window})",
        "detection_rate": f"detection rate (rolling mean of {window} episodes)",
    }
    for k, (label, cols) in enumerate(series.items()):
        color = cmap(k % cmap.N)
        for ax, c in zip(axes, _CURVE_COLUMNS, strict=True):
            y = cols[c]
            x = np.arange(1, y.shape[1] + 1)
            seeds = n_seeds[label]
            ax.plot(
                x, y.mean(axis=0), color=color, lw=1.5, label=f"{label} ({seeds} seed{'s' * (seeds > 1)})"
            )
            if seeds > 1:
                ax.fill_between(x, y.min(axis=0), y.max(axis=0), color=color, alpha=0.2, lw=0)
    for ax, c in zip(axes, _CURVE_COLUMNS, strict=True):
        ax.set_xlabel("training episode")
        ax.set_ylabel(ylabels[c])
        ax.grid(alpha=0.3)
    axes[0].set_title("Total team reward during training (mean, min..max over seeds)")
    axes[1].set_title("Detection rate during training (mean, min..max over seeds)")
    axes[0].legend(loc="best", fontsize="small")
    return _save_figure(fig, path, dpi)


# -- validation curves of training configurations ---------------------------------------
_LINE_STYLES = (("-", "o"), ("--", "s"), (":", "^"))


def line_style(k: int, cmap: Any) -> tuple[Any, str, str]:
    """``(color, line style, marker)`` of line ``k``: the colormap's colours, then the same
    colours dashed with another marker, so no two of the first ``3 * cmap.N`` lines look alike."""
    ls, marker = _LINE_STYLES[(k // cmap.N) % len(_LINE_STYLES)]
    return cmap(k % cmap.N), ls, marker


def learning_curves_figure(
    curves: Mapping[str, Sequence[Mapping[str, Sequence[float]]]],
    path: str | Path,
    title: str = "validation detection rate",
    reference: Mapping[str, float] | None = None,
    *,
    panels: Sequence[tuple[str, str]] = (("detection_rate", "detection rate on validation episodes"),),
    dpi: int = DPI,
) -> Path:
    """Validation curves against env steps, one line per configuration: the mean over its
    seeds with a min..max band, seeds cut to the evaluations all of them reached; one panel
    per entry of ``panels``.

    :param curves: config -> one ``{"env_steps": [...], "detection_rate": [...]}`` per seed
        (and every other key ``panels`` names).
    :param path: the PNG to write.
    :param title: the figure's title.
    :param reference: label -> a constant drawn as a dashed line on the first panel (e.g. the
        heuristic's rate on the same validation episodes).
    :param panels: ``(curve key, y label)`` per panel, side by side; a config without the key
        (e.g. no filter, so no ``filter_ll``) is left out of that panel.
    :param dpi: resolution of the PNG.
    :return: ``path``.
    :raises ValueError: no configuration with any evaluation.
    """
    from matplotlib import colormaps

    series = {k: [c for c in v if len(c["detection_rate"])] for k, v in curves.items()}
    series = {k: v for k, v in series.items() if v}
    if not series:
        raise ValueError("learning_curves_figure: no configuration has an evaluation")
    cmap = colormaps["tab10"]
    wide = len(series) > 8 and len(panels) == 1
    fig = _figure((12.0 if wide else 9.0 if len(panels) == 1 else 6.5 * len(panels), 5.0))
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    for ax, (key, ylabel) in zip(axes, panels, strict=True):
        for k, (label, seeds) in enumerate(series.items()):
            if not all(len(c.get(key, ())) for c in seeds):
                continue
            n = min(len(c["env_steps"]) for c in seeds)
            n = min(n, *(len(c[key]) for c in seeds))
            x = np.asarray(seeds[0]["env_steps"][:n], dtype=float)
            y = np.stack([np.asarray(c[key][:n], dtype=float) for c in seeds])
            color, ls, marker = line_style(k, cmap)  # the same style per config in every panel
            ax.plot(x, y.mean(axis=0), color=color, ls=ls, lw=1.6, marker=marker, ms=3,
                    label=f"{label} ({len(seeds)} seed{'s' * (len(seeds) > 1)})")  # fmt: skip
            if len(seeds) > 1:
                ax.fill_between(x, y.min(axis=0), y.max(axis=0), color=color, alpha=0.15, lw=0)
        if ax is axes[0]:
            for name, value in (reference or {}).items():
                ax.axhline(value, color="black", ls="--", lw=1.0, label=name)
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(series) > 8 and len(panels) == 1:  # many lines: the legend beside, not on them
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
        else:
            ax.legend(loc="best", fontsize="small")
    if len(panels) == 1:
        axes[0].set_title(f"{title} (mean, min..max over seeds)")
    else:
        fig.suptitle(f"{title} (mean, min..max over seeds)")
    return _save_figure(fig, path, dpi)


# -- filters by time since the last detection ------------------------------------------
def dt_split_figure(
    rows_by_dataset: Mapping[str, Sequence[dict]], path: str | Path, *, dpi: int = DPI
) -> Path:
    """LL (top) and ADE (bottom) of every filter per bin of time since the last detection,
    one column per dataset, grouped bars, the bins' share of the rows under their labels.

    :param rows_by_dataset: dataset -> table rows with ``label`` and ``by_dt`` (bin ->
        ``{"share", "ll", "ade"}``), as :func:`sb3_pmc.paper.filter_tables.build_tables` returns.
    :param path: the PNG to write.
    :param dpi: resolution of the PNG.
    :return: ``path``.
    :raises ValueError: no dataset or no rows.
    """
    if not rows_by_dataset or not all(rows_by_dataset.values()):
        raise ValueError("dt_split_figure needs rows for at least one dataset")
    datasets = list(rows_by_dataset)
    fig = _figure((5.5 * len(datasets) + 1.0, 6.4))
    axes = np.asarray(fig.subplots(2, len(datasets), squeeze=False))
    for col, dataset in enumerate(datasets):
        rows = list(rows_by_dataset[dataset])
        bins = list(rows[0]["by_dt"])
        x = np.arange(len(bins))
        width = 0.8 / len(rows)
        for row_i, (metric, title) in enumerate((("ll", "LL ↑"), ("ade", "ADE ↓"))):
            ax = axes[row_i, col]
            for i, r in enumerate(rows):
                values = [r["by_dt"][b][metric] for b in bins]
                ax.bar(
                    x - 0.4 + (i + 0.5) * width, values, width, label=r["label"], edgecolor="black", lw=0.4
                )
            shares = [rows[0]["by_dt"][b]["share"] for b in bins]
            ax.set_xticks(x, [f"{b}\n({s:.0%} of rows)" for b, s in zip(bins, shares, strict=True)])
            ax.set_title(f"{dataset} dataset: {title}")
            ax.axhline(0.0, color="black", lw=0.6)
            ax.grid(axis="y", alpha=0.3)
        axes[1, col].set_xlabel("steps since the team's last detection")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize="small")
    fig.suptitle("Filters by time since the last detection (test split, mean over seeds)")
    return _save_figure(fig, path, dpi)


# -- Table 3 as bars -----------------------------------------------------------------------
_BAR_METRICS = (
    ("detection_rate", "detection rate"),
    ("closest_distance", "closest distance (fraction of map)"),
    ("reward", "reward"),
)


def metric_bars(rows: list[dict], path: str | Path, paper: dict | None = None, *, dpi: int = DPI) -> Path:
    """Detection rate, closest distance and reward of each team as bars (mean, std error bars).

    :param rows: ``{"team": label, "summary": {...}}`` in the order to draw, the summary with
        ``detection_rate_mean`` / ``_std``, ``closest_distance_mean`` / ``_std`` and
        ``reward_mean`` / ``_std`` (over episodes; other keys are ignored). Labels ending in
        ``"+MADDPG"`` are coloured as learning teams, the rest as scripted ones; a row with
        ``"reference"`` (not observation-only: the oracle) is drawn white and hatched. The
        error bars of detection rate and closest distance (never negative) stop at zero.
    :param path: the PNG to write.
    :param paper: optional label -> ``{metric: (mean, std)}`` (as
        :data:`sb3_pmc.paper.numbers.TABLE3`); the paper's mean is marked on the bars of the rows it
        has.
    :param dpi: resolution of the PNG.
    :return: ``path``.
    :raises ValueError: no rows, or a row without a team or one of the summary values.
    """
    labels, means, stds = _bar_values(rows)
    learning = [lab.endswith("+MADDPG") for lab in labels]
    reference = [bool(row.get("reference")) for row in rows]
    fig = _figure((max(10.0, 3 * (0.42 * len(labels) + 1.2)), 5.2))
    axes = fig.subplots(1, 3)
    drew_paper = _draw_bars(axes, labels, means, stds, learning, reference, paper)
    handles = _bar_legend(learning, reference, drew_paper)
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize="small")
    fig.suptitle("Search teams on the test episodes (mean ± std over episodes)")
    return _save_figure(fig, path, dpi)


def _bar_values(rows: list[dict]) -> tuple[list[str], dict[str, list[float]], dict[str, list[float]]]:
    """The rows' labels and, per metric, their means and stds (a row lacking one: ValueError)."""
    if not rows:
        raise ValueError("metric_bars needs at least one row")
    labels: list[str] = []
    means = {m: [] for m, _ in _BAR_METRICS}
    stds = {m: [] for m, _ in _BAR_METRICS}
    for i, row in enumerate(rows):
        try:
            label, summary = str(row["team"]), row["summary"]
            for m, _ in _BAR_METRICS:
                means[m].append(float(summary[f"{m}_mean"]))
                stds[m].append(float(summary[f"{m}_std"]))
        except (KeyError, TypeError) as err:
            raise ValueError(f"metric_bars: row {i} ({row.get('team', '?')!r}) lacks {err}") from None
        labels.append(label)
    return labels, means, stds


def _draw_bars(
    axes: Any,
    labels: list[str],
    means: dict[str, list[float]],
    stds: dict[str, list[float]],
    learning: list[bool],
    reference: list[bool],
    paper: dict | None,
) -> bool:
    """One panel of bars per metric, the paper's means marked; whether any was marked."""
    colors = [
        "white" if ref else _LEARNING_COLOR if is_l else _SCRIPTED_COLOR
        for is_l, ref in zip(learning, reference, strict=True)
    ]
    hatches = ["//" if ref else "" for ref in reference]
    x = np.arange(len(labels))
    drew_paper = False
    for ax, (m, title) in zip(axes, _BAR_METRICS, strict=True):
        mean, std = np.asarray(means[m]), np.asarray(stds[m])
        # rates and distances are >= 0: the lower error bar stops at zero
        low = np.minimum(std, np.maximum(mean, 0.0)) if m != "reward" else std
        ax.bar(
            x,
            mean,
            yerr=np.stack([low, std]),
            color=colors,
            hatch=hatches,
            edgecolor="black",
            lw=0.6,
            capsize=3,
            error_kw={"lw": 0.9},
        )
        if paper:
            px = [i for i, lab in enumerate(labels) if m in paper.get(lab, {})]
            py = [float(paper[labels[i]][m][0]) for i in px]
            if px:
                ax.plot(px, py, ls="none", marker="D", ms=7, mfc="none", mec="black", mew=1.5, zorder=5)
                drew_paper = True
        ax.set_title(title)
        ax.set_xticks(x, labels, rotation=40, ha="right", fontsize="small")
        ax.axhline(0.0, color="black", lw=0.6)
        ax.grid(axis="y", alpha=0.3)
    return drew_paper


def _bar_legend(learning: list[bool], reference: list[bool], drew_paper: bool) -> list[Any]:
    """The legend's entries: learning, scripted, reference teams and the paper's marks, as drawn."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = []
    if any(learning):
        handles.append(Patch(facecolor=_LEARNING_COLOR, edgecolor="black", label="learning (MADDPG)"))
    if not all(le or ref for le, ref in zip(learning, reference, strict=True)):
        handles.append(Patch(facecolor=_SCRIPTED_COLOR, edgecolor="black", label="scripted"))
    if any(reference):
        handles.append(
            Patch(facecolor="white", edgecolor="black", hatch="//", label="reference, not observation-only")
        )
    if drew_paper:
        handles.append(
            Line2D(
                [],
                [],
                ls="none",
                marker="D",
                ms=7,
                mfc="none",
                mec="black",
                mew=1.5,
                label="paper (their domain)",
            )
        )
    return handles


# -- side-by-side replay -------------------------------------------------------------------
def caption_height(size: int) -> int:
    """Height in pixels of the caption band above a replay panel of side ``size``."""
    return max(14, round(size * 0.075))


def _caption(panel: np.ndarray, label: str, t: int, detected: bool, ended: bool) -> Image.Image:
    """The panel with a band above it: team label, step, "detected" / "ended"."""
    from fugitive_escape.render import load_font

    size = panel.shape[1]
    band = caption_height(size)
    image = Image.new("RGB", (size, band + panel.shape[0]), _CAPTION_BG)
    image.paste(Image.fromarray(panel), (0, band))
    draw = ImageDraw.Draw(image)
    font = load_font(max(8, round(band * 0.55)))
    pad = max(2, round(band * 0.25))
    y = band / 2
    draw.text((pad, y), f"{label}   t = {t}", fill=_CAPTION_FG, font=font, anchor="lm")
    status = "detected" if detected else ""
    if ended:
        status = f"{status}  ended" if status else "ended"
    if status:
        color = _CAPTION_DETECTED if detected else _CAPTION_MUTED
        draw.text((size - pad, y), status, fill=color, font=font, anchor="rm")
    return image


def _mixture_gaussians(filt: Any, observation: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The filter's mixture for one searcher's observation, as ``draw_frame`` gaussians."""
    import torch

    mix = filt.predict(torch.as_tensor(np.asarray(observation)[None], dtype=torch.float32))
    weights, means, sigmas = mix.weights[0].numpy(), mix.means[0].numpy(), mix.sigmas[0].numpy()
    return [(float(w), m, s) for w, m, s in zip(weights, means, sigmas, strict=True)]


def _play(
    policy: Any,
    seed: int,
    env_kwargs: Mapping[str, Any],
    filt: Any,
    every: int,
    size: int,
    max_steps: int | None,
) -> tuple[dict[int, np.ndarray], dict[int, bool], int]:
    """One episode of ``policy``: frames at steps 0, every, 2 every, ... and the last step.

    :return: ``(frames by step, detected by step, episode length in steps)``.
    """
    import fugitive_escape
    from fugitive_escape.render import draw_frame, play_episode
    from sb3_pmc.teams import dict_policy

    env = fugitive_escape.parallel_env(render_mode="rgb_array", **env_kwargs)
    if hasattr(policy, "seed_copies"):  # a scripted team: its generators follow the episode seed
        policy.seed_copies([seed])
    first = env.possible_agents[0]
    frames: dict[int, np.ndarray] = {}
    detected: dict[int, bool] = {}

    def draw(step: int, observations: dict, infos: dict) -> None:
        gaussians = _mixture_gaussians(filt, observations[first]) if filt is not None else None
        # env.render() draws world and trail the same way; draw_frame adds the mixture
        frames[step] = draw_frame(env.world, list(env.trail), size=size, gaussians=gaussians)
        info = next(iter(infos.values()), {})
        detected[step] = bool(np.any(info.get("detected_by", False)))

    _, steps = play_episode(env, dict_policy(policy, env.possible_agents), seed, max_steps, every, draw)
    env.close()
    return frames, detected, steps


def _hstack(images: Sequence[Image.Image], gap: int = GAP) -> Image.Image:
    width = sum(im.width for im in images) + gap * (len(images) - 1)
    out = Image.new("RGB", (width, max(im.height for im in images)), _GAP_COLOR)
    x = 0
    for im in images:
        out.paste(im, (x, 0))
        x += im.width + gap
    return out


def _vstack(images: Sequence[Image.Image], gap: int = GAP) -> Image.Image:
    height = sum(im.height for im in images) + gap * (len(images) - 1)
    out = Image.new("RGB", (max(im.width for im in images), height), _GAP_COLOR)
    y = 0
    for im in images:
        out.paste(im, (0, y))
        y += im.height + gap
    return out


def strip_steps(length: int, recorded: set[int] | Sequence[int], n: int) -> list[int]:
    """``n`` steps evenly spaced over an episode of ``length`` steps (at ``(2k + 1) / 2n`` of
    it: 1/6, 1/2, 5/6 for three), each moved to the nearest step in ``recorded``.

    :param length: steps of the (shorter) episode.
    :param recorded: steps with a frame.
    :param n: how many steps.
    """
    available = np.array(sorted(recorded))
    targets = [length * (2 * k + 1) / (2 * n) for k in range(n)]
    return [int(available[np.argmin(np.abs(available - t))]) for t in targets]


@dataclass
class ReplayImages:
    """What :func:`replay_images` renders (before anything is written).

    :param frames: the GIF's frames, ``(H, W, 3)`` uint8, one per drawn step.
    :param steps: the step each frame shows.
    :param strip: the strip image (one row per team).
    :param strip_steps: the step of each column of the strip.
    :param lengths: each team's episode length in steps.
    :param legend_rows: ``(frames, strip)``: the rows of the legend band at the bottom of
        the GIF frames and of the strip (``(0, 0)`` without a legend).
    """

    frames: list[np.ndarray]
    steps: list[int]
    strip: Image.Image
    strip_steps: list[int]
    lengths: list[int]
    legend_rows: tuple[int, int] = (0, 0)


def replay_images(
    teams: list[tuple[str, object]],
    seed: int,
    filter_checkpoint: str | Path | None = None,
    env_kwargs: dict | None = None,
    every: int = 2,
    size: int = 384,
    strip_frames: int = 3,
    max_steps: int | None = None,
    legend: bool = True,
) -> ReplayImages:
    """Play and draw the episodes of :func:`side_by_side_replay` without writing any file.

    :param teams: ``(label, policy)`` per team (see :func:`side_by_side_replay`).
    :param seed: the env seed of the episode.
    :param filter_checkpoint: optional ``detections`` filter checkpoint to overlay.
    :param env_kwargs: arguments of ``fugitive_escape.parallel_env``.
    :param every: draw one frame every this many steps.
    :param size: side of each map panel in pixels.
    :param strip_frames: columns of the strip.
    :param max_steps: stop each episode after this many steps.
    :param legend: add a legend band below the panels of the frames and the strip.
    :return: the frames, their steps, the strip, the episode lengths and the legend's rows.
    :raises ValueError: as :func:`side_by_side_replay`.
    """
    _check_replay_args(teams, every, strip_frames, size, max_steps)
    env_kwargs = dict(env_kwargs or {})
    filt = _replay_filter(filter_checkpoint, env_kwargs)
    played = [
        (label, *_play(policy, seed, env_kwargs, filt, every, size, max_steps)) for label, policy in teams
    ]
    all_steps, gif_frames = _gif_frames(played)
    steps, strip = _strip(played, strip_frames)
    lengths = [n for _, _, _, n in played]
    if not legend:
        return ReplayImages(gif_frames, all_steps, strip, steps, lengths)

    # the legend below the panels, one band as wide as the frame (the strip), the same in every frame
    from fugitive_escape.render import legend_scale, with_legend

    scale, mixture = legend_scale(size), filt is not None
    evaders = int(env_kwargs.get("n_evaders", 1))  # one "evader e" line each, in its colour
    height = gif_frames[0].shape[0]
    gif_frames = [with_legend(f, gaussians=mixture, scale=scale, n_evaders=evaders) for f in gif_frames]
    strip_array = with_legend(np.asarray(strip), gaussians=mixture, scale=scale, n_evaders=evaders)
    legend_rows = (gif_frames[0].shape[0] - height, strip_array.shape[0] - strip.height)
    return ReplayImages(gif_frames, all_steps, Image.fromarray(strip_array), steps, lengths, legend_rows)


def _check_replay_args(
    teams: list[tuple[str, object]], every: int, strip_frames: int, size: int, max_steps: int | None
) -> None:
    if not teams:
        raise ValueError("side_by_side_replay needs at least one team")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if strip_frames < 1:
        raise ValueError(f"strip_frames must be >= 1, got {strip_frames}")
    if size < 16:
        raise ValueError(f"size must be >= 16 pixels, got {size}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")


def _replay_filter(filter_checkpoint: str | Path | None, env_kwargs: dict) -> Any:
    """The ``detections`` filter drawn over the replay (``None`` without a checkpoint)."""
    if filter_checkpoint is None:
        return None
    from fugitive_escape.config import FugitiveConfig
    from fugitive_escape.observation import ObservationLayout
    from sb3_pmc.filters import load_filter

    layout = ObservationLayout.for_config(FugitiveConfig.from_kwargs(**env_kwargs))
    filt = load_filter(filter_checkpoint, expected_layout=layout)
    if filt.input_kind != "detections":
        raise ValueError(
            f"the {filt.arch!r} filter reads windows of the team's observations; "
            "side_by_side_replay draws detections filters only (pmc, fc)"
        )
    return filt


def _gif_frames(played: list[tuple]) -> tuple[list[int], list[np.ndarray]]:
    """The GIF: every step any team drew, the teams side by side (an ended one holds its last frame)."""

    def panel(label: str, frames: dict, detected: dict, length: int, step: int) -> Image.Image:
        held = max(s for s in frames if s <= step)  # an ended episode holds its last frame
        return _caption(frames[held], label, held, detected[held], ended=step > length)

    all_steps = sorted(set().union(*(frames.keys() for _, frames, _, _ in played)))
    gif_frames = [
        np.asarray(_hstack([panel(lab, fr, det, n, step) for lab, fr, det, n in played]))
        for step in all_steps
    ]
    return all_steps, gif_frames


def _strip(played: list[tuple], strip_frames: int) -> tuple[list[int], Image.Image]:
    """The strip: a few moments of the shorter episode that every team drew, one row per team."""
    shortest = min(n for _, _, _, n in played)
    common = set.intersection(*(set(s for s in frames if s <= shortest) for _, frames, _, _ in played))
    steps = strip_steps(shortest, common, strip_frames)
    rows = [
        _hstack([_caption(fr[s], lab, s, det[s], ended=False) for s in steps]) for lab, fr, det, _ in played
    ]
    return steps, _vstack(rows)


def side_by_side_replay(
    teams: list[tuple[str, object]],
    seed: int,
    gif_path: str | Path,
    strip_path: str | Path,
    filter_checkpoint: str | Path | None = None,
    env_kwargs: dict | None = None,
    every: int = 2,
    size: int = 384,
    strip_frames: int = 3,
    max_steps: int | None = None,
    legend: bool = True,
) -> tuple[Path, Path]:
    """The same episode played by each team, side by side: an animated GIF and a PNG strip.

    Each team plays env seed ``seed`` in its own env (a scripted team's generators are
    re-seeded for the episode with ``seed_copies([seed])``, as the evaluation does, so two
    calls give identical files). A frame is drawn at step 0, every ``every`` steps and at
    each team's last step; GIF frame ``k`` shows every team at the ``k``-th step of the
    union of those steps, and a team whose episode has ended holds its last frame (its
    caption says "ended"). The strip has one row per team and ``strip_frames`` columns at
    1/6, 1/2, 5/6 (for three) of the shorter episode, each moved to the nearest step that
    every team drew. Below the panels of the GIF and the strip, a legend band names every
    mark (the mixture's ellipses only with a filter).

    :param teams: ``(label, policy)`` per team; ``policy`` has SB3's ``predict`` over one
        copy's ``(n_searchers, obs_dim)`` batch (rows in ``env.possible_agents`` order): a
        scripted team or a trained model.
    :param seed: the env seed of the episode.
    :param gif_path: the GIF to write (one panel per team, left to right).
    :param strip_path: the PNG strip to write.
    :param filter_checkpoint: optional ``detections`` filter (PMC or FC) checkpoint; its
        mixture, computed from the first searcher's observation of each team's own episode,
        is drawn on that team's panels.
    :param env_kwargs: arguments of ``fugitive_escape.parallel_env``.
    :param every: draw one frame every this many steps.
    :param size: side of each team's map panel in pixels (a caption band is added above).
    :param strip_frames: columns of the strip.
    :param max_steps: stop each episode after this many steps.
    :param legend: add the legend band.
    :return: ``(gif_path, strip_path)``.
    :raises ValueError: no teams, ``every < 1``, ``strip_frames < 1``, ``size < 16``,
        ``max_steps < 1``, or a filter that reads observation windows.
    """
    images = replay_images(
        teams, seed, filter_checkpoint, env_kwargs, every, size, strip_frames, max_steps, legend
    )
    from fugitive_escape.env import FugitiveEscapeEnv
    from fugitive_escape.render import save_gif

    gif = save_gif(images.frames, gif_path, fps=FugitiveEscapeEnv.metadata["render_fps"])
    buf = io.BytesIO()
    images.strip.save(buf, format="PNG")
    return Path(gif), atomic_write_bytes(strip_path, buf.getvalue())


def multi_evader_figure(study: dict[str, Any], path: str | Path, *, dpi: int = DPI) -> Path:
    """Detection rate per team and evader count (bars), and for two evaders the searchers
    near the least followed evader over time (lines), from a study of
    :func:`sb3_pmc.paper.multi_evader.run_study`.

    :param study: the study.
    :param path: the PNG to write.
    :param dpi: resolution.
    """

    fig = _figure((11.0, 4.2))
    bars, lines = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.4, 1.0]})
    teams = study["teams"]
    counts = study["counts"]
    width = 0.8 / len(counts)
    x = np.arange(len(teams))
    for j, n in enumerate(counts):
        vals = [study["cells"][str(n)][t]["summary"]["detection_rate_mean"] if "summary" in study["cells"][str(n)][t]
                else np.nan for t in teams]  # fmt: skip
        bars.bar(
            x + (j - (len(counts) - 1) / 2) * width, vals, width, label=f"{n} evader{'s' if n > 1 else ''}"
        )
    bars.set_xticks(x, [study["labels"][t] for t in teams], rotation=25, ha="right", fontsize=7)
    bars.set_ylabel("detection rate (mean over evaders)")
    bars.set_ylim(0, 1)
    bars.legend(fontsize=8)
    if 2 in counts:
        for t in teams:
            cell = study["cells"]["2"][t]
            if "split" not in cell:
                continue
            prof = np.asarray(cell["split"]["profile"])[:, 1]
            seen = np.asarray(cell["split"]["profile_steps"])[:, 1] > 0  # both evaders in the game
            steps = (np.arange(len(prof)) + 0.5) * cell["split"]["profile_bin_steps"]
            lines.plot(steps[seen], prof[seen], marker="o", ms=3, label=cell["team"])
        lines.axhline(3.0, color="0.6", lw=0.8, ls="--")
        lines.set_xlabel("step")
        lines.set_ylabel("searchers near the least followed evader")
        lines.set_title("two evaders, both in the game: how the six searchers split", fontsize=9)
        lines.set_ylim(0, 3.2)
        lines.legend(fontsize=6)
    else:
        lines.set_axis_off()
    return _save_figure(fig, path, dpi)
