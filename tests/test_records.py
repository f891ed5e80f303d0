"""sb3_pmc.common.records: file hashes, payload keys, reading and writing records."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from sb3_pmc.common.records import file_sha256, payload_key, read_record, text_key, write_record


def test_file_sha256_is_the_hash_of_the_bytes_also_past_one_block(tmp_path):
    data = bytes(range(256)) * 5000  # over the 1 MiB read block
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    assert file_sha256(path) == hashlib.sha256(data).hexdigest()
    assert file_sha256(str(path)) == file_sha256(path)


def test_payload_key_is_the_sorted_json_hash_and_ignores_dict_order():
    payload = {"b": [1, 2.5, None], "a": {"y": True, "x": "s"}}
    want = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()
    assert payload_key(payload) == want
    assert payload_key({"a": {"x": "s", "y": True}, "b": [1, 2.5, None]}) == want
    assert payload_key({**payload, "b": [1, 2.5]}) != want
    # values JSON cannot hold count as their str (as the Table 3 and ablation keys always did)
    assert payload_key({"p": Path("a/b")}) == payload_key({"p": "a/b"})
    assert text_key("heuristic 7 20") == hashlib.sha256(b"heuristic 7 20").hexdigest()


def test_write_record_is_indented_json_and_reads_back(tmp_path):
    path = tmp_path / "sub" / "r.json"
    record = {"key": "k", "value": [1, 2]}
    assert write_record(path, record) == path
    assert path.read_text() == json.dumps(record, indent=2) + "\n"
    assert read_record(path, "k") == record
    assert read_record(path) == record  # no key: any record
    assert read_record(path, "other") is None
    assert not list(path.parent.glob(".*.tmp"))  # the temp file was renamed into place


@pytest.mark.parametrize("content", ["{", "[1, 2]", '"text"', '{"value": 1}'])
def test_a_corrupt_file_reads_as_no_record_unless_refused(tmp_path, content):
    path = tmp_path / "r.json"
    path.write_text(content)
    assert read_record(path, "k", fields=("key",)) is None
    assert read_record(tmp_path / "absent.json", "k") is None
    assert read_record(tmp_path, "k") is None  # a folder is no record either


def test_a_refused_record_names_the_file_and_what_to_do(tmp_path):
    path = tmp_path / "r.json"
    kwargs = {"refuse_as": "Table 3 run record", "redo": "train that run again", "fields": ("key", "seed")}
    assert read_record(tmp_path / "absent.json", "k", **kwargs) is None
    path.write_text("{")
    with pytest.raises(ValueError) as err:
        read_record(path, "k", **kwargs)
    assert str(err.value) == (
        f"Table 3 run record {path} is corrupt (Expecting property name enclosed in double quotes: "
        "line 1 column 2 (char 1)); delete it to train that run again"
    )
    path.write_text("[1]")
    with pytest.raises(
        ValueError, match=r"^Table 3 run record .* is corrupt: expected a JSON object, got list$"
    ):
        read_record(path, "k", **kwargs)
    path.write_text('{"key": "k"}')
    with pytest.raises(
        ValueError, match=r"^Table 3 run record .* lacks seed; delete it to train that run again$"
    ):
        read_record(path, "k", **kwargs)
    path.write_text('{"key": "k", "seed": 1}')
    assert read_record(path, "k", **kwargs) == {"key": "k", "seed": 1}
    assert read_record(path, "another", **kwargs) is None  # stale: another key
