"""Records of finished Table 3 runs (:mod:`sb3_pmc.paper.table3_records`): what their key covers,
and that a corrupt record is refused."""

from __future__ import annotations

import json

import pytest

from sb3_pmc.paper import table3_records as rec


def _block(path) -> dict:
    return {
        "n_timesteps": 1000,
        "learning_starts": 100,
        "policy_kwargs": {"features_extractor": {"variant": "filter", "filter_checkpoint": str(path)}},
    }


def test_the_key_follows_the_filter_file_not_its_path(tmp_path):
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(b"weights")
    b.write_bytes(b"weights")
    key = rec.run_key(rec.block_for_key(_block(a)), 7, 50, 100000)
    assert rec.run_key(rec.block_for_key(_block(b)), 7, 50, 100000) == key  # same file elsewhere
    b.write_bytes(b"refitted")
    assert rec.run_key(rec.block_for_key(_block(b)), 7, 50, 100000) != key
    block = rec.block_for_key(_block(a))
    assert block["policy_kwargs"]["features_extractor"]["filter_checkpoint"] == {"sha256": rec.file_sha256(a)}


@pytest.mark.parametrize(
    "change", ["seed", "episodes", "eval_seed", "n_timesteps", "learning_starts"], ids=lambda c: c
)
def test_every_setting_of_a_run_is_in_its_key(tmp_path, change):
    (tmp_path / "f.pt").write_bytes(b"w")
    args = {"seed": 7, "episodes": 50, "eval_seed": 100000}
    block = rec.block_for_key(_block(tmp_path / "f.pt"))
    key = rec.run_key(block, args["seed"], args["episodes"], args["eval_seed"])
    if change in args:
        args[change] += 1
    else:
        block[change] += 1
    assert rec.run_key(block, args["seed"], args["episodes"], args["eval_seed"]) != key


def test_a_block_naming_a_missing_filter_is_refused_by_name(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing\.pt"):
        rec.block_for_key(_block(tmp_path / "missing.pt"))


def test_records_round_trip_and_stale_or_absent_ones_read_as_none(tmp_path):
    record = {f: None for f in rec.RECORD_FIELDS} | {"key": "k", "variant": "PMC-Heu", "seed": 3}
    path = rec.write_record(tmp_path, record)
    assert path == rec.record_path(tmp_path, "PMC-Heu", 3)
    assert rec.read_record(path, "k") == record
    assert rec.read_record(path, "another key") is None
    assert rec.read_record(tmp_path / "absent.json", "k") is None


@pytest.mark.parametrize(
    "text, problem",
    [("{truncated", "is corrupt"), ("[1, 2]", "expected a JSON object"), (json.dumps({"key": "k"}), "lacks")],
    ids=["not-json", "a-list", "fields-missing"],
)
def test_a_corrupt_record_is_refused_naming_the_file(tmp_path, text, problem):
    path = tmp_path / "PMC-Heu_s3.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"PMC-Heu_s3.json.*{problem}"):
        rec.read_record(path, "k")
