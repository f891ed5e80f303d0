"""Filter datasets of several evaders: one-evader rows per evader, fitted and scored as any
one-evader dataset, each (episode, evader) its own sequence; one evader stays as it was."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest

import fugitive_escape
from sb3_pmc import collect as collect_command
from sb3_pmc import fit_filter
from sb3_pmc.data import collection as collect_cli
from sb3_pmc.data import dataset as ds
from sb3_pmc.data.ahead import shift_targets
from sb3_pmc.data.dataset import DatasetError, load_dataset, save_dataset
from sb3_pmc.data.rollout import collect_episodes
from sb3_pmc.filters import load_filter
from sb3_pmc.filters.fit import evaluate_filter
from sb3_pmc.filters.training_data import FilterData
from sb3_pmc.teams import make_team

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_FILTER = ROOT / "pretrained" / "pmc_heuristic.pt"
HIDEOUT = [323, 1623]
#: two evaders, the first starting 20 cells from the only known hideout (it leaves the game
#: on its first step), the second far from every hideout; the layout of the default game,
#: so the shipped one-evader filter reads it
LEAVES = {
    "n_evaders": 2,
    "known_hideout_candidates": [HIDEOUT],
    "evader_starts": [[HIDEOUT[0] + 20, HIDEOUT[1]], [2300, 2300]],
    "camera_at_evader_start": False,
}
TWO = {"n_evaders": 2}
STEPS = 20
SEEDS = [3, 4]


@pytest.fixture(scope="module")
def rows():
    return collect_episodes("heuristic", SEEDS, LEAVES, max_steps=STEPS)


def _expected_rows(env_kwargs: dict, seed: int, max_steps: int) -> dict[str, np.ndarray]:
    """An episode's per-evader rows, rebuilt step by step from the env and its infos."""
    env = fugitive_escape.parallel_env(**env_kwargs)
    lay, agents, size = env.layout, env.possible_agents, env.config.map_size
    one = lay.single_evader_layout()
    team = make_team("heuristic", env.config, seed=seed)
    obs, infos = env.reset(seed=seed)
    steps = [(np.stack([obs[a] for a in agents]), infos[agents[0]], np.ones(lay.n_evaders, dtype=bool))]
    start = np.ones(1, dtype=bool)
    while env.agents and len(steps) <= max_steps:
        actions, _ = team.predict(steps[-1][0], episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        before = steps[-1][1]["evader_in_game"]  # who plays the step that leads to the next row
        obs, _, _, _, infos = env.step({a: actions[i] for i, a in enumerate(agents)})
        steps.append((np.stack([obs[a] for a in agents]), infos[agents[0]], before))
    out: dict[str, list] = {k: [] for k in (*ds.ARRAYS, ds.EVADER_ARRAY)}
    for e in range(lay.n_evaders):
        for observations, info, playing in steps:
            if not playing[e]:
                continue
            view = np.stack([lay.single_evader_view(o, e) for o in observations]).astype(np.float32)
            out["observations"].append(view)
            out["detection_fields"].append(view[0, one.detection_slice])
            out["evader_position"].append(np.float32(info["evader_position"][e] / size))
            out["evader_velocity"].append(np.float32(info["evader_velocity"][e]))
            out["detected"].append(bool(info["detected_by"][e].any()))
            out["episode"].append(seed)
            out["t"].append(info["t"])
            out["evader"].append(e)
    dtypes = {"detected": bool, "episode": np.int64, "t": np.int32, "evader": np.int64}
    return {k: np.array(v, dtype=dtypes.get(k, np.float32)) for k, v in out.items()}


def test_a_two_evader_episode_gives_each_evaders_one_evader_rows(rows):
    expected = {k: np.concatenate([_expected_rows(LEAVES, s, STEPS)[k] for s in SEEDS]) for k in rows}
    assert sorted(rows) == sorted([*ds.ARRAYS, ds.EVADER_ARRAY])
    for name, value in expected.items():
        np.testing.assert_array_equal(rows[name], value, err_msg=name)
        assert rows[name].dtype == value.dtype, name
    one = fugitive_escape.parallel_env(**LEAVES).layout.single_evader_layout()
    assert rows["observations"].shape[1:] == (6, one.size) and one.size == 35
    # evader 0 leaves the game early: its rows stop at the step it reached the hideout
    for seed in SEEDS:
        mine = (rows["episode"] == seed) & (rows["evader"] == 0)
        assert mine.sum() == 2  # t = 0 and the step it arrives
        np.testing.assert_array_equal(rows["t"][mine], np.arange(mine.sum()))
        theirs = (rows["episode"] == seed) & (rows["evader"] == 1)
        np.testing.assert_array_equal(rows["t"][theirs], np.arange(STEPS + 1))


def test_a_two_evader_dataset_is_a_one_evader_dataset_with_an_evader_array(rows, tmp_path):
    save_dataset(tmp_path / "d", rows, LEAVES, "heuristic", SEEDS)
    loaded = load_dataset(tmp_path / "d")
    for name in (*ds.ARRAYS, ds.EVADER_ARRAY):
        np.testing.assert_array_equal(loaded[name], rows[name])
    np.testing.assert_array_equal(loaded.evader, rows["evader"])
    assert loaded.n_evaders == 2 and loaded.metadata[ds.EVADERS_FIELD] == 2
    assert loaded.layout == fugitive_escape.parallel_env().layout  # version 1, the default game's
    assert loaded.metadata["layout"]["version"] == "fugitive-escape-obs-1"


def test_rows_that_do_not_fit_the_evader_count_are_refused(rows, tmp_path):
    one_evader = {k: v for k, v in rows.items() if k != ds.EVADER_ARRAY}
    with pytest.raises(ValueError, match=r"a dataset of n_evaders=2 .* needs the 'evader' array"):
        save_dataset(tmp_path / "a", one_evader, LEAVES, "heuristic", SEEDS)
    with pytest.raises(
        ValueError, match=r"belongs to a dataset of several evaders, but its env has n_evaders=1"
    ):
        save_dataset(tmp_path / "b", rows, {}, "heuristic", SEEDS)
    bad = dict(rows) | {"evader": rows["evader"] + 1}
    with pytest.raises(ValueError, match=r"must hold evader indices 0..1, got 1..2"):
        save_dataset(tmp_path / "c", bad, LEAVES, "heuristic", SEEDS)
    save_dataset(tmp_path / "d", rows, LEAVES, "heuristic", SEEDS)
    meta_path = tmp_path / "d" / ds.METADATA_FILE
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps(meta | {"n_evaders": 3}))
    with pytest.raises(DatasetError, match=r"says n_evaders = 3 but its env_kwargs make 2 evader"):
        load_dataset(tmp_path / "d")


def test_sequence_windows_stay_within_one_evader(rows, tmp_path):
    save_dataset(tmp_path / "d", rows, LEAVES, "heuristic", SEEDS)
    dataset = load_dataset(tmp_path / "d")
    data = FilterData(dataset, "sequence", window=4)
    obs = dataset["observations"]
    for seed in SEEDS:
        first = int(np.flatnonzero((dataset["episode"] == seed) & (dataset["evader"] == 1))[0])
        x, _ = data.batch(np.array([first, first + 2]))
        # evader 1's first row repeats itself, never reaching into evader 0's rows before it
        np.testing.assert_array_equal(x[0].numpy(), np.stack([obs[first]] * 4))
        np.testing.assert_array_equal(x[1].numpy(), obs[[first, first, first + 1, first + 2]])
    train, val = data.split_by_episode(0.5, seed=0)
    for part in (train, val):  # whole episodes, both evaders of one on the same side
        assert set(dataset["episode"][part]) and np.isin(dataset["evader"][part], [0, 1]).all()
        for seed in set(dataset["episode"][part].tolist()):
            assert {0, 1} <= set(dataset["evader"][part][dataset["episode"][part] == seed].tolist())
    assert not set(dataset["episode"][train]) & set(dataset["episode"][val])


def test_shifted_targets_stay_within_each_evaders_rows(rows, tmp_path):
    save_dataset(tmp_path / "d", rows, LEAVES, "heuristic", SEEDS)
    dataset = load_dataset(tmp_path / "d")
    shifted = shift_targets(dataset, 1)
    keep = np.zeros(len(dataset), dtype=bool)
    for seed in SEEDS:
        for e in (0, 1):
            mine = np.flatnonzero((dataset["episode"] == seed) & (dataset["evader"] == e))
            keep[mine[:-1]] = True
    np.testing.assert_array_equal(shifted["evader"], dataset["evader"][keep])
    np.testing.assert_array_equal(shifted["t"], dataset["t"][keep])
    np.testing.assert_array_equal(
        shifted["evader_position"], dataset["evader_position"][np.flatnonzero(keep) + 1]
    )


def test_the_one_evader_filter_is_scored_per_evader(rows, tmp_path, capsys):
    from sb3_pmc import score_filter  # new here: imported in the test, so the others run on older code

    save_dataset(tmp_path / "d", rows, LEAVES, "heuristic", SEEDS)
    model = load_filter(SHIPPED_FILTER)
    metrics = evaluate_filter(model, tmp_path / "d", by_evader=True)
    for e in (0, 1):  # each evader's rows alone, as a dataset of their own
        mine = rows["evader"] == e
        alone = {k: v[mine] for k, v in rows.items() if k != ds.EVADER_ARRAY}
        save_dataset(tmp_path / f"e{e}", alone, {}, "heuristic", SEEDS)
        expected = evaluate_filter(model, tmp_path / f"e{e}")
        assert metrics["per_evader"][e] == {"evader": e, **expected}
    assert metrics["n_rows"] == len(rows["t"])
    assert {k: metrics[k] for k in ("ll", "ade", "ctp", "n_rows")} == evaluate_filter(model, tmp_path / "d")
    out = tmp_path / "score.json"
    argv = ["--filter", str(SHIPPED_FILTER), "--data", str(tmp_path / "d"), "--by-evader", "--out", str(out)]
    assert score_filter.main(argv) == metrics
    printed = capsys.readouterr().out
    assert (
        "(2 evader(s), 2 episodes)" in printed
        and f"evader 1   {metrics['per_evader'][1]['n_rows']:>8}" in printed
    )
    record = json.loads(out.read_text())
    assert record["metrics"] == metrics and record["n_evaders"] == 2
    assert record["filter_sha256"] == hashlib.sha256(SHIPPED_FILTER.read_bytes()).hexdigest()


def test_score_filter_refuses_bad_input_in_one_line(rows, tmp_path, capsys):
    from sb3_pmc import score_filter

    save_dataset(tmp_path / "d", rows, LEAVES, "heuristic", SEEDS)
    cases = [
        (
            ["--filter", str(tmp_path / "none.pt"), "--data", str(tmp_path / "d")],
            "--filter .*none.pt is not a file",
        ),
        (["--filter", str(SHIPPED_FILTER), "--data", str(tmp_path / "x")], "--data: .* is not a dataset"),
    ]
    save_dataset(tmp_path / "small", collect_episodes("random", [1], {"max_timesteps": 5}), {"max_timesteps": 5},
                 "random", [1])  # fmt: skip
    cases.append((["--filter", str(SHIPPED_FILTER), "--data", str(tmp_path / "small")], "--filter: .*layout"))
    for argv, message in cases:
        with pytest.raises(SystemExit) as stop:
            score_filter.main(argv)
        assert stop.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert re.search(message, err), err


def test_fit_filter_fits_a_two_evader_dataset_unchanged(tmp_path, capsys):
    collect_command.main(["--policy", "heuristic", "--episodes", "3", "--seed", "5", "--max-steps", "15",
                          "--env-kwargs", "n_evaders:2", "--out", str(tmp_path / "d")])  # fmt: skip
    assert "3 episodes, 96 rows (one-evader rows of each of 2 evaders)" in capsys.readouterr().out
    result = fit_filter.main(["--model", "pmc", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "f.pt"),
                              "--params", "epochs:1", "--no-progress"])  # fmt: skip
    model = load_filter(result.path)
    assert model.layout == fugitive_escape.parallel_env().layout
    metrics = evaluate_filter(model, tmp_path / "d", by_evader=True)
    assert [m["n_rows"] for m in metrics["per_evader"]] == [48, 48]
    assert np.isfinite([metrics["ll"], *(m["ll"] for m in metrics["per_evader"])]).all()


def _collect(argv: list[str]) -> None:
    collect_command.main(argv)


def test_a_resumed_two_evader_collection_is_the_whole_one_and_mixing_is_refused(
    tmp_path, monkeypatch, capsys
):
    base = ["--policy", "heuristic", "--episodes", "3", "--seed", "3", "--max-steps", "6"]
    two = [*base, "--env-kwargs", "n_evaders:2"]
    _collect([*two, "--out", str(tmp_path / "whole")])
    worker = collect_cli._worker

    def interrupted(job):
        if job[1] == 5:
            raise KeyboardInterrupt
        return worker(job)

    partial = str(tmp_path / "partial")
    monkeypatch.setattr(collect_cli, "_worker", interrupted)
    with pytest.raises(SystemExit):
        _collect([*two, "--out", partial])
    monkeypatch.undo()
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:  # a one-evader command does not complete it
        _collect([*base, "--out", partial, "--resume"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert (
        f"the partial dataset in {partial} was collected with env_kwargs {{'n_evaders': 2}}, this command has {{}}"
        in err
    )
    _collect([*two, "--out", partial, "--resume"])
    whole, resumed = load_dataset(tmp_path / "whole"), load_dataset(partial)
    for name in (*ds.ARRAYS, ds.EVADER_ARRAY):
        np.testing.assert_array_equal(resumed[name], whole[name])
    assert resumed.metadata["data_sha256"] == whole.metadata["data_sha256"]


#: one-evader collections whose every array must stay as the code before several evaders
#: collected them (``tests/data/one_evader_dataset_reference.json``, written by
#: :func:`one_evader_digests` on that code, commit dd32b3c's ``sb3_pmc/data``)
ONE_EVADER_CASES = {
    "heuristic_capped": ("heuristic", [7, 8, 9], {}, 50),
    "heuristic_n_evaders_1": ("heuristic", [7], {"n_evaders": 1}, 40),
    "random_short": ("random", [1, 2], {"max_timesteps": 30}, None),
}
REFERENCE = Path(__file__).parent / "data" / "one_evader_dataset_reference.json"


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + np.ascontiguousarray(a).tobytes()).hexdigest()


def one_evader_digests(folder: Path) -> dict[str, dict]:
    """Per case: the sha256 of every array of its collected dataset, and the npz's members."""
    out = {}
    for name, (policy, seeds, env_kwargs, max_steps) in ONE_EVADER_CASES.items():
        rows = collect_episodes(policy, seeds, env_kwargs, max_steps)
        save_dataset(folder / name, rows, env_kwargs, policy, seeds)
        with np.load(folder / name / ds.DATA_FILE) as npz:
            members = list(npz.files)
        meta = json.loads((folder / name / ds.METADATA_FILE).read_text())
        out[name] = {
            "arrays": {k: _digest(rows[k]) for k in sorted(rows)},
            "npz_members": members,
            "metadata_fields": sorted(meta),
            "layout": meta["layout"],
        }
    return out


def test_one_evader_datasets_stay_as_they_were(tmp_path):
    assert one_evader_digests(tmp_path) == json.loads(REFERENCE.read_text())["cases"]


@pytest.mark.parametrize(
    ("kwarg", "message"),
    [
        ("n_evaders:0", "n_evaders must be >= 1, got 0"),
        ("max_timestep:3", "unknown argument(s) max_timestep"),
    ],
)
def test_collect_refuses_env_arguments_that_make_no_env_in_one_line(tmp_path, capsys, kwarg, message):
    out = tmp_path / "d"
    with pytest.raises(SystemExit) as stop:  # before: a ValueError traceback from the first episode
        _collect(["--policy", "heuristic", "--episodes", "1", "--out", str(out), "--env-kwargs", kwarg])
    assert stop.value.code == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .splitlines()[-1]
        .startswith(f"python -m sb3_pmc.collect: error: --env-kwargs: {message}")
    )
    assert not out.exists()
