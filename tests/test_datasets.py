"""Filter datasets: round trip, refusal of mismatched or corrupt data, interrupted writes."""

from __future__ import annotations

import json
import re
import shlex

import numpy as np
import pytest

from sb3_pmc import collect as collect_command
from sb3_pmc.data import collection as collect_cli
from sb3_pmc.data import dataset as ds
from sb3_pmc.data.dataset import DatasetError, load_dataset, save_dataset
from sb3_pmc.data.rollout import collect_episodes

SMALL = {"max_timesteps": 25}


@pytest.fixture(scope="module")
def rows():
    return collect_episodes("heuristic", [3, 4], SMALL)


def test_rows_hold_every_step_of_every_episode(rows):
    t, ep = rows["t"], rows["episode"]
    assert set(ep.tolist()) == {3, 4}
    for e in (3, 4):
        np.testing.assert_array_equal(t[ep == e], np.arange((ep == e).sum()))
    n = len(t)
    assert rows["observations"].shape == (n, 6, 35)
    assert rows["detection_fields"].shape == (n, 13)
    np.testing.assert_array_equal(rows["detection_fields"], rows["observations"][:, 0, 22:])
    assert ((rows["evader_position"] >= 0) & (rows["evader_position"] <= 1)).all()


def test_round_trip_gives_identical_arrays(rows, tmp_path):
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    loaded = load_dataset(tmp_path / "d")
    for name in ds.ARRAYS:
        np.testing.assert_array_equal(loaded[name], rows[name])
        assert loaded[name].dtype == rows[name].dtype
    assert loaded.metadata["policy"] == "heuristic"
    assert loaded.metadata["seeds"] == [3, 4]
    assert loaded.metadata["env_kwargs"] == SMALL
    assert loaded.layout.size == 35
    np.testing.assert_array_equal(loaded.episodes, [3, 4])


def test_collection_is_the_same_with_workers(rows):
    parallel = collect_cli.collect("heuristic", [3, 4], SMALL, workers=2, progress=False)
    for name in ds.ARRAYS:
        np.testing.assert_array_equal(parallel[name], rows[name])


def test_mismatched_layout_is_refused(rows, tmp_path):
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    meta_path = tmp_path / "d" / ds.METADATA_FILE
    meta = json.loads(meta_path.read_text())
    meta["layout"]["fields"]["time"] = [0, 2]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="does not match the current env"):
        load_dataset(tmp_path / "d")


def test_dataset_for_another_env_is_refused_against_an_expected_layout(rows, tmp_path):
    import fugitive_escape

    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    other = fugitive_escape.parallel_env(n_search_parties=4).layout
    with pytest.raises(DatasetError, match="does not match"):
        load_dataset(tmp_path / "d", expected_layout=other)


def test_corrupt_data_is_refused(rows, tmp_path):
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    data = tmp_path / "d" / ds.DATA_FILE
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="hash"):
        load_dataset(tmp_path / "d")


def test_other_format_and_missing_folder_are_refused(rows, tmp_path):
    with pytest.raises(DatasetError, match="not a dataset"):
        load_dataset(tmp_path / "nothing")
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    meta_path = tmp_path / "d" / ds.METADATA_FILE
    meta_path.write_text(json.dumps(json.loads(meta_path.read_text()) | {"format": "v0"}))
    with pytest.raises(DatasetError, match="format"):
        load_dataset(tmp_path / "d")


def _n_rows_plus_one(meta):
    return meta | {"n_rows": meta["n_rows"] + 1}


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        # a JSON list used to raise AttributeError: 'list' object has no attribute 'get'
        (lambda meta: [meta], r"metadata.json is corrupt: expected a JSON object .* got a JSON array"),
        (lambda meta: "a dataset", r"metadata.json is corrupt: .* got a JSON string"),
        # a wrong n_rows used to load silently
        (_n_rows_plus_one, r"metadata.json says n_rows = {n_plus_1} but data.npz holds {n} rows"),
        (lambda meta: {k: v for k, v in meta.items() if k != "n_rows"}, r"says n_rows = None but"),
        (lambda meta: meta | {"env_kwargs": ["max_timesteps"]}, r"'env_kwargs' must be a JSON object"),
        (lambda meta: meta | {"env_kwargs": {"max_timestep": 25}}, r"env_kwargs do not make a valid env"),
    ],
    ids=["list", "string", "n_rows_mismatch", "n_rows_missing", "env_kwargs_list", "env_kwargs_bad"],
)
def test_malformed_metadata_is_refused_naming_the_file(rows, tmp_path, edit, message):
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    meta_path = tmp_path / "d" / ds.METADATA_FILE
    meta = json.loads(meta_path.read_text())
    n = len(rows["t"])
    assert meta["n_rows"] == n
    meta_path.write_text(json.dumps(edit(meta)))
    with pytest.raises(DatasetError, match=message.format(n=n, n_plus_1=n + 1)) as err:
        load_dataset(tmp_path / "d")
    assert str(tmp_path / "d") in str(err.value)


def test_arrays_that_disagree_are_refused(rows, tmp_path):
    import hashlib

    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    data_path, meta_path = tmp_path / "d" / ds.DATA_FILE, tmp_path / "d" / ds.METADATA_FILE
    short = dict(rows) | {"t": rows["t"][:-1]}
    np.savez_compressed(data_path, **short)
    meta = json.loads(meta_path.read_text())
    meta["data_sha256"] = hashlib.sha256(data_path.read_bytes()).hexdigest()  # a consistent forgery
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(
        DatasetError, match=rf"arrays disagree on the number of rows: .*'t': {len(rows['t']) - 1}"
    ):
        load_dataset(tmp_path / "d")
    np.savez_compressed(data_path, **{k: v for k, v in rows.items() if k != "detected"})
    meta["data_sha256"] = hashlib.sha256(data_path.read_bytes()).hexdigest()
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"lacks the arrays \['detected'\]"):
        load_dataset(tmp_path / "d")


def test_interrupted_write_leaves_nothing_that_loads(rows, tmp_path, monkeypatch):
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])  # an older, complete dataset

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ds, "write_json", crash)  # dies after the data, before the metadata
    with pytest.raises(KeyboardInterrupt):
        save_dataset(tmp_path / "d", rows, SMALL, "random", [3, 4], overwrite=True)
    with pytest.raises(DatasetError, match="interrupted"):
        load_dataset(tmp_path / "d")
    assert not list((tmp_path / "d").glob("*.tmp"))


def _collect(argv: list[str]) -> None:
    """``python -m sb3_pmc.collect`` in this process; a Ctrl-C that escapes it fails the test
    (instead of stopping the session)."""
    try:
        collect_command.main(argv)
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C escaped the command as a KeyboardInterrupt traceback")


def test_interrupted_collection_writes_nothing(tmp_path, monkeypatch):
    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(collect_cli, "_worker", crash)  # before any episode finished
    with pytest.raises(SystemExit) as stop:
        _collect(["--policy", "random", "--episodes", "1", "--out", str(tmp_path / "d")])
    assert stop.value.code == 130
    with pytest.raises(DatasetError):
        load_dataset(tmp_path / "d")
    assert list(tmp_path.iterdir()) == []


WORKER = collect_cli._worker


def _interrupt_at(monkeypatch, seed: int) -> None:
    """Ctrl-C when the in-process collection reaches episode ``seed``."""

    def interrupted(job):
        if job[1] == seed:
            raise KeyboardInterrupt
        return WORKER(job)

    monkeypatch.setattr(collect_cli, "_worker", interrupted)


COLLECT = ["--policy", "heuristic", "--episodes", "6", "--seed", "3", "--env-kwargs", "max_timesteps:12"]


def test_a_resumed_collection_is_the_same_dataset_as_one_uninterrupted_run(tmp_path, monkeypatch, capsys):
    _collect([*COLLECT, "--out", str(tmp_path / "whole")])
    partial = str(tmp_path / "partial")
    for stop_at in (5, 7):  # interrupted twice: seeds 3-4 kept, then 5-6 added
        _interrupt_at(monkeypatch, stop_at)
        with pytest.raises(SystemExit) as stop:
            _collect([*COLLECT, "--out", partial, *(["--resume"] if stop_at == 7 else [])])
        assert stop.value.code == 130
        resume = shlex.join(["python", "-m", "sb3_pmc.collect", *COLLECT, "--out", partial, "--resume"])
        assert capsys.readouterr().err.strip().splitlines()[-1] == (
            f"interrupted: wrote the {stop_at - 3} finished episodes of 6 to {partial} as a partial dataset "
            f"(loaders refuse it); complete it with {resume}"
        )
        with pytest.raises(DatasetError, match=re.escape(f"({stop_at - 3} of 6 episodes: its collection was "
                                                         f"interrupted); complete it with {resume}")):  # fmt: skip
            load_dataset(partial)
        assert load_dataset(partial, allow_partial=True).metadata["seeds"] == list(range(3, stop_at))
    monkeypatch.undo()
    _collect([*COLLECT, "--out", partial, "--resume"])
    whole, resumed = load_dataset(tmp_path / "whole"), load_dataset(partial)
    for name in ds.ARRAYS:
        np.testing.assert_array_equal(resumed[name], whole[name])
    assert resumed.metadata["data_sha256"] == whole.metadata["data_sha256"]
    assert {k: v for k, v in resumed.metadata.items() if k != "provenance"} == {
        k: v for k, v in whole.metadata.items() if k != "provenance"
    }


def test_a_partial_dataset_is_refused_until_completed(tmp_path, monkeypatch, capsys):
    out = str(tmp_path / "d")
    _interrupt_at(monkeypatch, 5)
    with pytest.raises(SystemExit):
        _collect([*COLLECT, "--out", out])
    monkeypatch.undo()
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:  # without --resume: said what it holds
        _collect([*COLLECT, "--out", out])
    assert stop.value.code == 2
    assert re.search(rf"{re.escape(out)} holds a partial dataset; complete it with .* --resume, or pass --overwrite$",
                     capsys.readouterr().err.strip())  # fmt: skip
    for other, what in ((["--max-steps", "4"], "max_steps None"), (["--seed", "4"], "seeds 3..8")):
        argv = [*COLLECT, "--out", out, "--resume", *other]
        with pytest.raises(SystemExit):
            _collect(argv)
        assert f"the partial dataset in {out} was collected with {what}" in capsys.readouterr().err
    from sb3_pmc import fit_filter

    with pytest.raises(SystemExit):
        fit_filter.main(["--model", "pmc", "--data", out, "--out", str(tmp_path / "f.pt")])
    assert "--data: " in (err := capsys.readouterr().err) and "is a partial dataset" in err


@pytest.mark.parametrize("steps", ["0", "-3"])
def test_a_step_cap_below_one_is_refused(tmp_path, steps, capsys):
    with pytest.raises(SystemExit) as stop:
        _collect(
            ["--policy", "random", "--episodes", "1", "--max-steps", steps, "--out", str(tmp_path / "d")]
        )
    assert stop.value.code == 2
    assert (
        f"--max-steps must be >= 1 (leave it out for whole episodes), got {steps}" in capsys.readouterr().err
    )
    assert not (tmp_path / "d").exists()
    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        collect_cli.collect("random", [0], max_steps=int(steps), progress=False)


def test_existing_output_is_refused_without_overwrite(rows, tmp_path, capsys):
    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    with pytest.raises(FileExistsError, match="--overwrite"):
        save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    with pytest.raises(SystemExit):
        collect_command.main(["--policy", "random", "--episodes", "1", "--out", str(tmp_path / "d")])
    assert "--overwrite" in capsys.readouterr().err


def test_collect_command_line(tmp_path):
    out = tmp_path / "random"
    collect_command.main(
        ["--policy", "random", "--episodes", "2", "--seed", "500", "--out", str(out),
         "--env-kwargs", "max_timesteps:10"]
    )  # fmt: skip
    d = load_dataset(out)
    np.testing.assert_array_equal(d.episodes, [500, 501])
    assert d.metadata["env_kwargs"] == {"max_timesteps": 10}
    assert len(d) == 22  # t = 0..10 for each episode (truncated at 10)


def test_dataset_files_get_ordinary_permissions(rows, tmp_path):
    import os
    import stat

    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    umask = os.umask(0)
    os.umask(umask)
    for name in (ds.DATA_FILE, ds.METADATA_FILE):
        assert stat.S_IMODE((tmp_path / "d" / name).stat().st_mode) == 0o666 & ~umask


# -- targets some steps ahead (sb3_pmc.data.ahead) -----------------------------------------
def test_shifted_targets_are_the_same_episode_steps_later(rows, tmp_path):
    from sb3_pmc.data.ahead import shift_targets
    from sb3_pmc.shift_dataset import main as ahead_main

    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    source = load_dataset(tmp_path / "d")
    for steps in (1, 3):
        out = shift_targets(source, steps)
        keep = []
        for e in (3, 4):
            idx = np.flatnonzero(rows["episode"] == e)
            keep.append((idx[:-steps], idx[steps:]))
        inputs = np.concatenate([k for k, _ in keep])
        ahead = np.concatenate([a for _, a in keep])
        for name in ("detection_fields", "observations", "detected", "episode", "t"):
            np.testing.assert_array_equal(out[name], rows[name][inputs])
        for name in ("evader_position", "evader_velocity"):
            np.testing.assert_array_equal(out[name], rows[name][ahead])
    ahead_main(["--data", str(tmp_path / "d"), "--out", str(tmp_path / "a")])
    written = load_dataset(tmp_path / "a")
    assert written.metadata["target_steps_ahead"] == 1
    assert written.metadata["source_data_sha256"] == source.metadata["data_sha256"]
    assert len(written) == len(source) - 2  # one row less per episode


def test_shifting_refuses_bad_steps_rows_out_of_order_and_clashing_metadata(rows, tmp_path):
    from sb3_pmc.data.ahead import shift_targets

    save_dataset(tmp_path / "d", rows, SMALL, "heuristic", [3, 4])
    source = load_dataset(tmp_path / "d")
    with pytest.raises(ValueError, match="steps must be >= 1"):
        shift_targets(source, 0)
    shuffled = ds.Dataset({k: v[::-1] for k, v in source.arrays.items()}, source.metadata)
    with pytest.raises(ValueError, match="not consecutive steps"):
        shift_targets(shuffled, 1)
    with pytest.raises(ValueError, match="may not replace the standard fields"):
        save_dataset(tmp_path / "x", rows, SMALL, "heuristic", [3, 4], extra_metadata={"policy": "random"})
    assert not (tmp_path / "x").exists()
