"""The figure files: training curves, Table-3 bars and the side-by-side replay."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

import fugitive_escape
from fugitive_escape.render import legend_band, legend_height, legend_scale
from sb3_pmc.paper.figures import (
    GAP,
    caption_height,
    line_style,
    metric_bars,
    replay_images,
    rolling_mean,
    side_by_side_replay,
    strip_steps,
    training_curves,
)
from sb3_pmc.paper.numbers import TABLE3
from sb3_pmc.teams import dict_policy, make_team

HEADER = "episode,env_steps,team_reward,detection_rate,closest_distance,length,reached_hideout\n"
PMC_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "filters" / "pmc_heuristic.pt"


def write_progress(path: Path, n: int, rng: np.random.Generator) -> Path:
    lines = [
        f"{e + 1},{300 * (e + 1)},{e / n + rng.normal(0, 0.2):.4f},{rng.uniform(0, 1):.4f},0.05,300,0\n"
        for e in range(n)
    ]
    path.write_text(HEADER + "".join(lines))
    return path


def config():
    return fugitive_escape.FugitiveConfig.from_kwargs()


def scripted_teams() -> list[tuple[str, object]]:
    cfg = config()
    return [("Heuristic", make_team("heuristic", cfg, seed=0)), ("Random", make_team("random", cfg, seed=0))]


def episode_length(team, seed: int) -> int:
    """Steps of one unrendered episode of ``team`` (seeded as the replay seeds it)."""
    env = fugitive_escape.parallel_env()
    team.seed_copies([seed])
    act = dict_policy(team, env.possible_agents)
    obs, _ = env.reset(seed=seed)
    steps = 0
    while env.agents:
        obs, *_ = env.step(act(obs, env))
        steps += 1
    return steps


@pytest.fixture(scope="module")
def pmc_checkpoint(tmp_path_factory) -> Path:
    """The fitted PMC filter if the repo has it, else an untrained one."""
    if PMC_CHECKPOINT.exists():
        return PMC_CHECKPOINT
    import torch

    from sb3_pmc.filters.pmc import PMCFilter

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("filters") / "pmc_untrained.pt"
    PMCFilter(fugitive_escape.ObservationLayout.for_config(config())).save(path)
    return path


# -- training curves -----------------------------------------------------------------------
def test_rolling_mean_is_trailing_with_partial_start():
    np.testing.assert_allclose(rolling_mean(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    np.testing.assert_allclose(rolling_mean(np.arange(5.0), 1), np.arange(5.0))


def test_training_curves_writes_a_png(tmp_path):
    rng = np.random.default_rng(0)
    runs = {
        "PMC(Heu)+MADDPG": [write_progress(tmp_path / f"pmc{s}.csv", 40 + 5 * s, rng) for s in range(2)],
        "BaseObs+MADDPG": [write_progress(tmp_path / f"base{s}.csv", 30, rng) for s in range(2)],
    }
    out = training_curves(runs, tmp_path / "figs" / "curves.png", window=5)
    assert out == tmp_path / "figs" / "curves.png"
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert im.width > 800 and 300 < im.height < im.width
    assert not list((tmp_path / "figs").glob(".*.tmp"))  # atomic write left no temp file


def test_training_curves_from_records_columns_draw_the_same_picture_as_from_the_csvs(tmp_path):
    from sb3_pmc.paper.figures import read_progress

    rng = np.random.default_rng(0)
    csvs = [write_progress(tmp_path / f"pmc{s}.csv", 40 + 5 * s, rng) for s in range(2)]
    columns = [{c: list(v) for c, v in read_progress(f).items()} for f in csvs]  # as a record keeps them
    a = training_curves({"PMC(Heu)+MADDPG": csvs}, tmp_path / "a.png", window=5)
    b = training_curves({"PMC(Heu)+MADDPG": columns}, tmp_path / "b.png", window=5)
    with Image.open(a) as ia, Image.open(b) as ib:
        np.testing.assert_array_equal(np.asarray(ia), np.asarray(ib))


def test_training_curves_skips_empty_rows_with_a_warning(tmp_path):
    rng = np.random.default_rng(1)
    (tmp_path / "empty.csv").write_text(HEADER)
    runs = {
        "FC(Heu)+MADDPG": [write_progress(tmp_path / "fc.csv", 25, rng), tmp_path / "empty.csv"],
        "Detections+MADDPG": [tmp_path / "empty.csv"],
    }
    with pytest.warns(UserWarning) as record:
        out = training_curves(runs, tmp_path / "curves.png")
    messages = [str(w.message) for w in record]
    assert any("empty.csv has no episodes" in m for m in messages)
    assert any("'Detections+MADDPG' has no data" in m for m in messages)
    with Image.open(out) as im:
        im.verify()


def test_training_curves_raises_when_nothing_can_be_plotted(tmp_path):
    (tmp_path / "header_only.csv").write_text(HEADER)
    (tmp_path / "no_bytes.csv").write_bytes(b"")
    runs = {"A+MADDPG": [tmp_path / "header_only.csv"], "B+MADDPG": [tmp_path / "no_bytes.csv"]}
    with pytest.warns(UserWarning), pytest.raises(ValueError, match=r"header_only\.csv.*no_bytes\.csv"):
        training_curves(runs, tmp_path / "curves.png")
    assert not (tmp_path / "curves.png").exists()


# -- Table-3 bars --------------------------------------------------------------------------
def summary(dr: float, cd: float, rw: float) -> dict:
    return {
        "detection_rate_mean": dr,
        "detection_rate_std": 0.1,
        "closest_distance_mean": cd,
        "closest_distance_std": 0.08,
        "reward_mean": rw,
        "reward_std": 0.3,
        "seed_detection_rate_std": 0.02,
    }


ROWS = [
    {"team": "Heuristic", "summary": summary(0.5, 0.06, 0.8)},
    {"team": "Random", "summary": summary(0.05, 0.2, -0.2)},
    {"team": "PMC(Heu)+MADDPG", "summary": summary(0.7, 0.03, 1.2)},
]


@pytest.mark.parametrize("paper", [None, TABLE3])
def test_metric_bars_writes_a_png(tmp_path, paper):
    out = metric_bars(ROWS, tmp_path / "bars.png", paper=paper)
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert im.width > 1000 and im.height > 400


def test_metric_bars_draw_a_reference_row_hatched_and_say_it_is_not_observation_only(tmp_path, monkeypatch):
    from sb3_pmc.paper import figures

    saved = []
    monkeypatch.setattr(figures, "_save_figure", lambda fig, path, dpi: saved.append(fig) or path)
    oracle = {"team": "Oracle", "summary": summary(0.93, 0.01, 1.5), "reference": "not observation-only"}
    metric_bars([*ROWS, oracle], tmp_path / "bars.png")
    (fig,) = saved
    for ax in fig.axes:
        assert [b.get_hatch() or "" for b in ax.patches] == ["", "", "", "//"]
    legend = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert legend == ["learning (MADDPG)", "scripted", "reference, not observation-only"]


def test_metric_bars_rejects_incomplete_rows(tmp_path):
    with pytest.raises(ValueError, match="at least one row"):
        metric_bars([], tmp_path / "bars.png")
    bad = {"team": "EED", "summary": {"detection_rate_mean": 0.5}}
    with pytest.raises(ValueError, match="EED"):
        metric_bars([*ROWS, bad], tmp_path / "bars.png")


# -- side-by-side replay -------------------------------------------------------------------
def gif_frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def test_strip_steps_spread_over_the_episode():
    assert strip_steps(60, range(0, 61, 2), 3) == [10, 30, 50]
    assert strip_steps(61, {0, 4, 8, 12, 60}, 1) == [12]


def test_side_by_side_replay_with_filter_is_deterministic(tmp_path, pmc_checkpoint):
    size = 128
    teams = scripted_teams()
    kwargs = {"filter_checkpoint": pmc_checkpoint, "every": 2, "size": size, "max_steps": 30}
    gif, strip = side_by_side_replay(teams, 7, tmp_path / "a.gif", tmp_path / "a.png", **kwargs)
    assert (gif, strip) == (tmp_path / "a.gif", tmp_path / "a.png")
    frames = gif_frames(gif)
    assert len(frames) == 16  # steps 0, 2, ..., 30
    band = caption_height(size)
    width = 2 * size + GAP
    assert frames[0].shape == (band + size + legend_height(width, True, legend_scale(size)), width, 3)
    with Image.open(strip) as im:  # 2 teams x 3 moments, each a captioned panel, and the legend
        width = 3 * size + 2 * GAP
        assert im.size == (width, 2 * (band + size) + GAP + legend_height(width, True, legend_scale(size)))
    # the same seed with the same (re-seeded) team objects gives the same files
    side_by_side_replay(teams, 7, tmp_path / "b.gif", tmp_path / "b.png", **kwargs)
    assert (tmp_path / "a.gif").read_bytes() == (tmp_path / "b.gif").read_bytes()
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    # the mixture is drawn: the frames differ from the ones without a filter
    kwargs["filter_checkpoint"] = None
    side_by_side_replay(scripted_teams(), 7, tmp_path / "c.gif", tmp_path / "c.png", **kwargs)
    assert not np.array_equal(gif_frames(tmp_path / "c.gif")[-1], frames[-1])


def test_replay_holds_the_last_frame_of_an_ended_episode(tmp_path):
    seed, every, size = 0, 10, 64
    lengths = [episode_length(team, seed) for _, team in scripted_teams()]
    assert lengths[0] != lengths[1]  # this seed's episodes end at different steps
    images = replay_images(scripted_teams(), seed, every=every, size=size)
    assert images.lengths == lengths
    drawn = sorted(set().union(*({*range(0, n + 1, every), n} for n in lengths)))
    assert images.steps == drawn
    assert len(images.frames) == len(drawn)
    # after its end the shorter episode's panel stays as it was at its last step
    short = int(np.argmin(lengths))
    band, left = caption_height(size), short * (size + GAP)
    legend_rows = images.legend_rows[0]
    held = [
        f[:-legend_rows, left : left + size]
        for s, f in zip(images.steps, images.frames, strict=True)
        if s >= lengths[short]
    ]
    assert len(held) >= 3
    for panel in held[2:]:
        np.testing.assert_array_equal(panel, held[1])  # held[0] is the last step, before "ended"
    np.testing.assert_array_equal(held[0][band:], held[1][band:])  # the same map
    # the strip's moments lie in the shorter episode, at about 1/6, 1/2, 5/6 of it
    n = lengths[short]
    assert all(
        abs(s - n * f) <= every for s, f in zip(images.strip_steps, (1 / 6, 1 / 2, 5 / 6), strict=True)
    )
    assert images.strip.size == (3 * size + 2 * GAP, 2 * (band + size) + GAP + images.legend_rows[1])


@pytest.mark.parametrize("with_filter", [False, True])
def test_replay_legend_is_a_band_below_unchanged_panels(with_filter, pmc_checkpoint):
    size = 96
    kwargs = {"filter_checkpoint": pmc_checkpoint if with_filter else None, "every": 5, "size": size}
    kwargs["max_steps"] = 20
    plain = replay_images(scripted_teams(), 3, legend=False, **kwargs)
    framed = replay_images(scripted_teams(), 3, **kwargs)
    assert plain.legend_rows == (0, 0)
    assert framed.steps == plain.steps and framed.strip_steps == plain.strip_steps
    scale = legend_scale(size)
    # GIF frames: the panels as they are without a legend, then the legend (the mixture's
    # entry only with a filter), the same in every frame
    width = plain.frames[0].shape[1]
    band = legend_band(width, gaussians=with_filter, scale=scale)
    assert framed.legend_rows[0] == band.shape[0] == legend_height(width, with_filter, scale)
    assert len(framed.frames) == len(plain.frames) == 5  # steps 0, 5, ..., 20
    for with_legend, without in zip(framed.frames, plain.frames, strict=True):
        h = without.shape[0]
        assert with_legend.shape == (h + band.shape[0], width, 3)
        np.testing.assert_array_equal(with_legend[:h], without)
        np.testing.assert_array_equal(with_legend[h:], band)
    # the strip: the same below its rows
    strip, strip0 = np.asarray(framed.strip), np.asarray(plain.strip)
    band = legend_band(strip0.shape[1], gaussians=with_filter, scale=scale)
    assert framed.legend_rows[1] == band.shape[0]
    np.testing.assert_array_equal(strip[: strip0.shape[0]], strip0)
    np.testing.assert_array_equal(strip[strip0.shape[0] :], band)
    assert strip.shape == (strip0.shape[0] + band.shape[0], strip0.shape[1], 3)


def test_side_by_side_replay_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="at least one team"):
        side_by_side_replay([], 0, tmp_path / "r.gif", tmp_path / "r.png")
    with pytest.raises(ValueError, match="every"):
        side_by_side_replay(scripted_teams(), 0, tmp_path / "r.gif", tmp_path / "r.png", every=0)


def test_learning_curves_lines_stay_distinguishable_past_the_colormap():
    """Regression: with 12 configs the tab10 colours repeated, so two lines looked alike."""
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    styles = [line_style(k, cmap) for k in range(3 * cmap.N)]
    assert len({(tuple(c), ls, m) for c, ls, m in styles}) == len(styles)
