"""The filter-fit records' keys, from a hash of the filters' code to what the code does.

Three key formats in turn:

- before ``behaviour-1``: :func:`legacy_job_key`, the job and its data and
  :func:`code_fingerprint`, the sha256 of the syntax trees of ``sb3_pmc/filters/*.py``. Any
  edit of those files, even one that left every output byte-identical, changed every key
  and so refitted every record (hours);
- ``behaviour-1``: :func:`behaviour1_job_key`, the job and its data and the exact hash of
  what the code does on a probe (:func:`sb3_pmc.filters.probe.behaviour_fingerprint`). A
  machine that rounds differently in the last bits (another CPU kind) gets other keys;
- ``behaviour-2`` (today): :func:`sb3_pmc.paper.filter_fits.job_key`, the job and its data,
  and the record's ``behaviour`` summary, matched up to rounding.

:func:`migrate_keys` moves the committed records on: a record whose ``behaviour-1`` key is
the one today's code gives on this machine, or whose old code-text key is the one of the
code it was fitted with (today's, or a revision named with ``code_at``, whose fit must
*behave* as today's on every record's probe: checked by running the probe against that
revision's files, read with ``git archive``), gets today's key and behaviour summary,
written atomically, nothing else changed. Any other record is left alone and reported
(``python -m sb3_pmc.filter_records --migrate``): a ``behaviour-1`` record can only be
moved on a machine that rounds as the one that wrote it. :func:`plan_records` says which
records the planner would reuse (``python -m sb3_pmc.filter_records``).
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pmc.common.records import payload_key, read_record, write_record
from sb3_pmc.paper.filter_fits import FitJob, job_key, keys_and_behaviours, reusable

REPO = Path(__file__).resolve().parents[2]
#: the modules whose syntax trees made the old key's code part
_FINGERPRINT_MODULES = ("base", "mixture", "metrics", "fit", "training_data", "pmc", "recurrent", "graph")


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return tree


def code_fingerprint(revision: str | None = None) -> str:
    """The old key's code part: sha256 of the filters' syntax trees (without docstrings or
    comments), of the files here or of git revision ``revision``.

    :raises ValueError: ``revision`` is not a revision of this repository.
    """
    digest = hashlib.sha256()
    for module in _FINGERPRINT_MODULES:
        rel = f"sb3_pmc/filters/{module}.py"
        if revision is None:
            source = (REPO / rel).read_text()
        else:
            done = subprocess.run(
                ["git", "show", f"{revision}:{rel}"], cwd=REPO, capture_output=True, text=True
            )
            if done.returncode:
                raise ValueError(f"cannot read {rel} at git revision {revision!r}: {done.stderr.strip()}")
            source = done.stdout
        tree = _strip_docstrings(ast.parse(source))
        digest.update(module.encode() + b"\0" + ast.dump(tree).encode() + b"\0")
    return digest.hexdigest()


def legacy_job_key(job: FitJob, train_sha256: str, test_sha256: str, fingerprint: str) -> str:
    """The key a record had before the format ``behaviour-1`` (``fingerprint``: its
    :func:`code_fingerprint`)."""
    payload = {"arch": job.arch, "config": job.config, "seed": job.seed, "train_sha256": train_sha256,
               "test_sha256": test_sha256, "code": fingerprint}  # fmt: skip
    return payload_key(payload)


def behaviour1_job_key(job: FitJob, train_sha256: str, test_sha256: str, behaviour: str) -> str:
    """The key a record had in the format ``behaviour-1`` (``behaviour``: its exact
    :func:`~sb3_pmc.filters.probe.behaviour_fingerprint`)."""
    payload = {"format": "behaviour-1", "arch": job.arch, "config": job.config, "seed": job.seed,
               "train_sha256": train_sha256, "test_sha256": test_sha256, "behaviour": behaviour}  # fmt: skip
    return payload_key(payload)


def job_of(record: dict[str, Any]) -> FitJob:
    """The fit job a record was written for."""
    j = record["job"]
    return FitJob(j["dataset"], j["row"], j["arch"], int(j["seed"]), j["config"])


_PROBE_SCRIPT = """
from __future__ import annotations
import json, sys
from typing import Any
import numpy as np
from sb3_pmc.data.dataset import Dataset
{outputs}
{hashing}
{source}
jobs = json.loads(sys.stdin.read())
probes = {{}}
out = {{}}
for name, job in jobs.items():
    if job["probe"] not in probes:
        arrays = dict(np.load(job["probe"] + ".npz"))
        probes[job["probe"]] = Dataset(arrays, json.loads(open(job["probe"] + ".json").read()))
    out[name] = behaviour_fingerprint(job["arch"], job["config"], job["seed"], probes[job["probe"]])
print(json.dumps(out))
"""


def behaviour_at(revision: str, jobs: dict[str, FitJob], probes: dict[str, Any]) -> dict[str, str]:
    """:func:`~sb3_pmc.filters.probe.behaviour_fingerprint` of each job run against the code of
    git revision ``revision`` (its ``sb3_pmc`` and ``envs`` from ``git archive``, in a
    subprocess).

    :param jobs: name -> job.
    :param probes: dataset -> its probe (:func:`~sb3_pmc.filters.probe.probe_dataset`).
    :raises RuntimeError: the revision cannot be read or the probe fails there.
    """
    from sb3_pmc.filters.probe import behaviour_fingerprint, outputs_hash, probe_outputs

    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        tree.mkdir()
        archive = subprocess.run(
            ["git", "archive", revision, "sb3_pmc", "envs"], cwd=REPO, capture_output=True
        )
        if archive.returncode:
            raise RuntimeError(f"git archive {revision}: {archive.stderr.decode().strip()}")
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
        for dataset, probe in probes.items():
            np.savez(Path(tmp) / f"{dataset}.npz", **probe.arrays)
            (Path(tmp) / f"{dataset}.json").write_text(json.dumps(probe.metadata))
        payload = {n: {"arch": j.arch, "config": j.config, "seed": j.seed, "probe": f"{tmp}/{j.dataset}"}
                   for n, j in jobs.items()}  # fmt: skip
        script = _PROBE_SCRIPT.format(
            outputs=inspect.getsource(probe_outputs),
            hashing=inspect.getsource(outputs_hash),
            source=inspect.getsource(behaviour_fingerprint),
        )
        env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{tree / 'envs'}"}
        done = subprocess.run([sys.executable, "-c", script], input=json.dumps(payload), capture_output=True,
                              text=True, env=env, cwd=tmp)  # fmt: skip
    if done.returncode:
        raise RuntimeError(f"the probe failed at {revision}: {done.stderr.strip().splitlines()[-1:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _read_records(
    records_dir: Path, data_dirs: dict, out: dict[str, list[str]]
) -> dict[str, tuple[Path, dict]]:
    """name -> (path, record) of the readable records of datasets in ``data_dirs``; the
    others go to ``out["unreadable"]`` / ``out["no_data"]``."""
    records: dict[str, tuple[Path, dict[str, Any]]] = {}
    for path in sorted(Path(records_dir).glob("*/*.json")):
        name = f"{path.parent.name}/{path.stem}"
        record = read_record(path, fields=("key", "job"))
        if record is None:
            out["unreadable"].append(name)
        elif record["job"]["dataset"] not in data_dirs:
            out["no_data"].append(name)
        else:
            records[name] = (path, record)
    return records


def plan_records(
    records_dir: str | Path, data_dirs: dict[str, tuple[str | Path, str | Path]]
) -> dict[str, list[str]]:
    """Which records the planner reuses: those holding the key of the job they record and a
    behaviour that matches today's code's (it fits and writes nothing).

    :param records_dir: ``<dataset>/<row>_s<seed>.json`` records.
    :param data_dirs: dataset -> (training folder, test folder).
    :return: record names by outcome: ``"reused"``, ``"refit"``, ``"no_data"``, ``"unreadable"``.
    """
    out: dict[str, list[str]] = {k: [] for k in ("reused", "refit", "no_data", "unreadable")}
    records = _read_records(Path(records_dir), data_dirs, out)
    jobs = [job_of(record) for _, record in records.values()]
    keys, behaviours = keys_and_behaviours(jobs, data_dirs)
    for (name, (_, record)), key, behaviour in zip(records.items(), keys, behaviours, strict=True):
        out["reused" if record["key"] == key and reusable(record, behaviour) else "refit"].append(name)
    return out


def migrate_keys(
    records_dir: str | Path,
    data_dirs: dict[str, tuple[str | Path, str | Path]],
    code_at: Sequence[str] = (),
    dry_run: bool = False,
) -> dict[str, list[str]]:
    """Give every record of an older key that today's code would reuse today's key and
    behaviour summary (the module docstring says which).

    :param records_dir: ``<dataset>/<row>_s<seed>.json`` records.
    :param data_dirs: dataset -> (training folder, test folder); records of other datasets
        are left alone (``"no_data"``).
    :param code_at: git revisions whose code may also have fitted a record of the code-text
        key: such a record is migrated only if that revision's probe behaviour equals today's.
    :param dry_run: say what would change, write nothing.
    :return: record names (``dataset/row_s<seed>``) by outcome: ``"migrated"``, ``"current"``
        (already today's key and a matching behaviour), ``"stale"`` (an older key of no
        accepted code, a ``behaviour-1`` key this machine's code does not give, or fitted by
        a revision that behaves otherwise), ``"no_data"``, ``"unreadable"``.
    """
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters.probe import behaviour_summary, outputs_hash, probe_dataset, probe_outputs

    out: dict[str, list[str]] = {k: [] for k in ("migrated", "current", "stale", "no_data", "unreadable")}
    records = _read_records(Path(records_dir), data_dirs, out)
    jobs = {name: job_of(record) for name, (_, record) in records.items()}
    pairs = {d: [load_dataset(p) for p in data_dirs[d]] for d in {j.dataset for j in jobs.values()}}
    shas = {d: [x.metadata["data_sha256"] for x in pair] for d, pair in pairs.items()}
    probes = {d: probe_dataset(pair[0]) for d, pair in pairs.items()}
    outputs = {n: probe_outputs(j.arch, j.config, j.seed, probes[j.dataset]) for n, j in jobs.items()}
    summary = {n: behaviour_summary(o) for n, o in outputs.items()}
    key = {n: job_key(j, *shas[j.dataset]) for n, j in jobs.items()}
    exact = {n: outputs_hash(o) for n, o in outputs.items()}  # behaviour_fingerprint, probed once
    fingerprints = {None: code_fingerprint(), **{rev: code_fingerprint(rev) for rev in code_at}}
    by_code: dict[str | None, list[str]] = {}
    movable: list[str] = []
    for name, (_, record) in records.items():
        job, old = jobs[name], record["key"]
        if old == key[name] and reusable(record, summary[name]):
            out["current"].append(name)
        elif old == behaviour1_job_key(job, *shas[job.dataset], exact[name]):
            movable.append(name)
        else:
            code = next(
                (c for c, fp in fingerprints.items() if legacy_job_key(job, *shas[job.dataset], fp) == old),
                "",
            )
            if code == "":
                out["stale"].append(name)
            else:
                by_code.setdefault(code, []).append(name)
    for code, names in by_code.items():
        then = exact if code is None else behaviour_at(code, {n: jobs[n] for n in names}, probes)
        for name in names:
            # that revision's fit does something else: a real change
            (movable if then[name] == exact[name] else out["stale"]).append(name)
    for name in sorted(movable):
        path, record = records[name]
        if not dry_run:
            write_record(path, {**record, "key": key[name], "behaviour": summary[name]})
        out["migrated"].append(name)
    out["stale"].sort()
    return out
