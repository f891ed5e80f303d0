"""The filter tables command end to end on a tiny budget, its fit records and resuming."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sb3_pmc import bench as bench_command
from sb3_pmc.fit_filter import DEFAULT_CONF
from sb3_pmc.paper import filter_fits
from sb3_pmc.paper.filter_fits import DT_BINS, FitJob, job_key, plan_jobs, split_by_time_since_detection

TINY = [
    "--train-episodes",
    "3",
    "--test-episodes",
    "1",
    "--budget",
    "0.01",
    "--jobs",
    "1",
    "--downstream-episodes",
    "0",
]


def _common(tmp_path) -> list[str]:
    return ["--data-dir", str(tmp_path / "data"), "--out-dir", str(tmp_path / "results")]


def test_filter_tables_end_to_end_with_seeds_ablation_and_dt_split(tmp_path, capsys):
    bench_command.main(
        ["filters", *_common(tmp_path), "--models", "fc", "pmc", "--policies", "heuristic",
         "--seeds", "0", "1", *TINY, "--downstream-episodes", "2"]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert "heuristic dataset (test split" in out and "PMC" in out
    results = tmp_path / "results"
    md = (results / "table2_filters_heuristic.md").read_text()
    assert "Command: `python" in md and "| PMC | 2 |" in md and "| FC (" in md
    assert "paper LL" in md and "The paper's claim on this dataset" in md and "PMC's worst seed" in md
    assert "FC's two mean parametrisations" in md and "fc_clip" in md and "fc_sigmoid" in md
    csv = (results / "table2_filters_heuristic.csv").read_text().splitlines()
    assert csv[0].startswith("# command:") and csv[3].startswith(
        "model,row,n_seeds,rt_s,rt_fused_s,ll,ll_std"
    )
    data = json.loads((results / "filters_heuristic.json").read_text())
    rows = data["heuristic"]
    assert [r["model"] for r in rows] == ["fc", "pmc"] and data["complete"]
    assert all(r["rt_s"] > 0 and r["n_seeds"] == 2 for r in rows)
    assert rows[1]["rt_fused_s"] > 0 and "rt_fused_s" not in rows[0]  # PMC's inference form only
    # the downstream column: the Highest-Prob rule with each row's first-seed filter, 2 episodes
    assert all(r["downstream_episodes"] == 2 and 0.0 <= r["downstream_detection"] <= 1.0 for r in rows)
    assert "Highest-Prob detection ↑" in md and "(2 of seeds 100000 on" in md
    assert "RT, PMC fused inference form" in md
    # the ablation: the authors' layout, each change back and each long-gap departure, 2 seeds each
    ablation = data["heuristic_ablation"]
    assert [r["row"] for r in ablation] == [*filter_fits.ABLATIONS, *filter_fits.GAP_ABLATIONS]
    ablation_md = (results / "filter_ablation_heuristic.md").read_text()
    assert "| sigmoid means | means=sigmoid | 2 |" in ablation_md
    assert (
        "| departure: the motion branch reads the last detection | motion_input=estimate_last | 2 |"
        in ablation_md
    )
    # the dt split: every bin for every row, shares summing to 1, and its figure
    for r in rows:
        assert list(r["by_dt"]) == [b for b, _, _ in DT_BINS]
        assert sum(v["share"] for v in r["by_dt"].values()) == pytest.approx(1.0)
    assert (results / "filter_dt_split.md").is_file() and (
        results / "figures" / "filter_dt_split.png"
    ).is_file()
    # one record per fit, and the first seed's table checkpoints for reproduce
    assert len(list((results / "filter_fits" / "heuristic").glob("*.json"))) == 2 * (2 + 6 + 4)
    assert (tmp_path / "data" / "filters" / "pmc_heuristic.pt").is_file()
    assert (tmp_path / "data" / "filters" / "fc_heuristic.pt").is_file()

    # a second run reuses the datasets and every fit from its record
    meta = (tmp_path / "data" / "heuristic_train" / "metadata.json").stat().st_mtime
    before = {p.name: p.read_text() for p in (results / "filter_fits" / "heuristic").glob("*.json")}
    bench_command.main(
        ["filters", *_common(tmp_path), "--models", "fc", "pmc", "--policies", "heuristic",
         "--seeds", "0", "1", *TINY]
    )  # fmt: skip
    assert "0 fitted now, 24 reused" in capsys.readouterr().out
    assert (tmp_path / "data" / "heuristic_train" / "metadata.json").stat().st_mtime == meta
    after = {p.name: p.read_text() for p in (results / "filter_fits" / "heuristic").glob("*.json")}
    assert after == before


def test_a_time_limit_stops_starting_fits_and_the_next_run_goes_on(tmp_path, capsys):
    args = ["filters", *_common(tmp_path), "--models", "pmc", "--policies", "random", "--seeds", "0", "1",
            "--ablation", *TINY]  # fmt: skip
    bench_command.main([*args, "--time-limit", "1e-9"])  # the first fit starts, no other
    out = capsys.readouterr().out
    assert "1 fitted now, 0 reused" in out and "1 left" in out and "run the same command again" in out
    assert not (tmp_path / "results" / "table1_filters_random.md").exists()
    bench_command.main(args)
    assert "1 fitted now, 1 reused" in capsys.readouterr().out
    assert (tmp_path / "results" / "table1_filters_random.md").is_file()


def test_a_record_of_another_config_is_refitted_not_reused(tmp_path, capsys):
    args = ["filters", *_common(tmp_path), "--models", "pmc", "--policies", "random", "--seeds", "0",
            "--ablation", *TINY]  # fmt: skip
    bench_command.main(args)
    capsys.readouterr()
    record = tmp_path / "results" / "filter_fits" / "random" / "pmc_s0.json"
    data = json.loads(record.read_text())
    data["key"] = "0" * 64  # as if fitted with another config, data or code
    record.write_text(json.dumps(data))
    bench_command.main(args)
    assert "1 fitted now, 0 reused" in capsys.readouterr().out
    assert json.loads(record.read_text())["key"] != "0" * 64


def test_filters_rt_retimes_the_table_checkpoints(tmp_path, capsys):
    bench_command.main(["filters", *_common(tmp_path), "--models", "fc", "pmc", "--policies", "random", "heuristic",
                "--seeds", "0", "--ablation", "--train-episodes", "2", "--test-episodes", "1",
                "--budget", "0.005"])  # fmt: skip
    from sb3_pmc.paper.filter_tables import time_checkpoints

    rows = time_checkpoints(tmp_path / "data" / "filters", tmp_path / "data", tmp_path / "results",
                            models=("fc", "pmc"), repeats=5)  # fmt: skip
    assert [(r["policy"], r["model"]) for r in rows] == [
        ("random", "fc"), ("random", "pmc"), ("heuristic", "fc"), ("heuristic", "pmc")
    ]  # fmt: skip
    md = (tmp_path / "results" / "filters_rt.md").read_text()
    assert "PMC / FC forward time, same run" in md and "Command:" in md


def by_name(jobs: list[FitJob]) -> dict[tuple[str, str, int], FitJob]:
    return {(j.dataset, j.row, j.seed): j for j in jobs}


def test_the_plan_fits_detection_filters_first_and_each_fit_once():
    jobs = plan_jobs(DEFAULT_CONF, ["random", "heuristic"], [0, 1, 2], 1, ["heuristic"])
    names = [f"{j.dataset}/{j.name}" for j in jobs]
    assert len(names) == len(set(names))
    per_dataset = 3 * 7 + 4  # pmc, its 4 departures + two FCs x 3 seeds, 4 sequence models x 1 seed
    # + 5 ablation rows (the authors' is pmc) and 3 long-gap rows (the fourth is the departure) x 3 seeds
    assert len(jobs) == 2 * per_dataset + 8 * 3
    assert (
        by_name(jobs)[("heuristic", "pmc_motion_last", 0)].config["hparams"]["motion_input"]
        == "estimate_last"
    )
    # seeds outermost: a run stopped early has the same seeds of both datasets
    assert [(j.dataset, j.seed) for j in jobs[:14:7]] == [("random", 0), ("heuristic", 0)]
    assert [j.row for j in jobs[:7]] == [
        "pmc",
        "pmc_motion_last",
        "pmc_motion_prior_last",
        "pmc_motion_prior_last_sigma",
        "pmc_motion_prior_track_sigma_joint",
        "fc_sigmoid",
        "fc_clip",
    ]
    sequence = [i for i, j in enumerate(jobs) if j.arch in filter_fits.SEQUENCE_MODELS]
    assert min(sequence) > max(i for i, j in enumerate(jobs) if j.arch not in filter_fits.SEQUENCE_MODELS)
    by = {(j.dataset, j.row, j.seed): j for j in jobs}
    assert by[("heuristic", "pmc_gate_scalar", 2)].config["hparams"]["gate"] == "scalar"
    assert by[("random", "fc_clip", 0)].config["hparams"]["means"] == "clip"
    assert by[("random", "lstm", 0)].config["epochs"] == 200
    with pytest.raises(ValueError, match="seq_seeds"):
        plan_jobs(DEFAULT_CONF, ["random"], [0], 2, [])


def test_job_key_changes_with_what_the_result_depends_on():
    cfg = {"hparams": {"hidden": 16}, "epochs": 200}
    job = FitJob("random", "pmc", "pmc", 0, cfg)
    base = job_key(job, "a", "b")
    assert base == job_key(FitJob("random", "pmc", "pmc", 0, dict(cfg)), "a", "b")
    assert base != job_key(FitJob("random", "pmc", "pmc", 1, cfg), "a", "b")
    assert base != job_key(FitJob("random", "pmc", "pmc", 0, {**cfg, "epochs": 10}), "a", "b")
    assert base != job_key(job, "x", "b") != job_key(job, "a", "x")


def test_the_old_code_fingerprint_ignores_docstrings_but_not_code():
    import ast

    from sb3_pmc.paper import filter_fit_keys

    src = 'def f(x):\n    """Doc."""\n    return x + 1\n'
    tree = filter_fit_keys._strip_docstrings(ast.parse(src))
    assert ast.dump(tree) == ast.dump(
        filter_fit_keys._strip_docstrings(ast.parse(src.replace("Doc.", "Other.")))
    )
    assert ast.dump(tree) != ast.dump(filter_fit_keys._strip_docstrings(ast.parse(src.replace("+ 1", "+ 2"))))
    assert len(filter_fit_keys.code_fingerprint()) == 64


# -- the records keyed by behaviour (what the code does), not by the code's text --------------
REPO = Path(__file__).resolve().parents[1]
#: a refactor of sb3_pmc/filters/mixture.py: a local renamed, two independent lines swapped
REFACTOR = (
    "        k = self.n_gaussians\n"
    "        weights = mixture_weights(self.logits(weights_in))\n"
    "        means = mixture_means(self.mean(means_in), self.means_mode).view(-1, k, 2)\n"
    "        sigmas = mixture_sigmas(self.sigma(sigmas_in), self.sigmas_mode).view(-1, k, 2)\n",
    "        n = self.n_gaussians\n"
    "        weights = mixture_weights(self.logits(weights_in))\n"
    "        sigmas = mixture_sigmas(self.sigma(sigmas_in), self.sigmas_mode).view(-1, n, 2)\n"
    "        means = mixture_means(self.mean(means_in), self.means_mode).view(-1, n, 2)\n",
)
#: a change of what the filters compute (the Gaussians' density, slightly)
CHANGE = ("0.5 * z * z).sum(dim=-1)", "0.5 * z * z * 1.001).sum(dim=-1)")


@pytest.fixture(scope="module")
def probe_data(tmp_path_factory):
    """``random_{train,test}`` dataset folders of four 40-step heuristic episodes each."""
    from sb3_pmc.data.dataset import save_dataset
    from sb3_pmc.data.rollout import collect_episodes

    root = tmp_path_factory.mktemp("probe_data")
    for split, seeds in (("train", [1, 2, 3, 4]), ("test", [500, 501])):
        rows = collect_episodes("heuristic", seeds, {"max_timesteps": 40})
        save_dataset(root / f"random_{split}", rows, {"max_timesteps": 40}, "heuristic", seeds)
    return root


def _probe_jobs() -> list[FitJob]:
    return plan_jobs(DEFAULT_CONF, ["random"], [0], 1, [], budget=0.01, models=("pmc", "fc", "lstm"))


def _write_records(records, data_dirs, jobs, keys, behaviours=None) -> None:
    """Records of ``jobs`` under ``keys``, with today's behaviour unless ``behaviours`` says
    otherwise (``None`` in it: a record without one, as the formats before ``behaviour-2``)."""
    from dataclasses import asdict

    from sb3_pmc.common.records import write_record

    if behaviours is None:
        behaviours = filter_fits.job_behaviours(jobs, data_dirs)
    for job, key, behaviour in zip(jobs, keys, behaviours, strict=True):
        record = {"key": key, "job": asdict(job), "test": {"ll": 1.0}}
        if behaviour is not None:
            record["behaviour"] = behaviour
        write_record(filter_fits.record_path(records, job), record)


def _plan_in_tree(tree, data_dirs, records) -> dict:
    """What the planner does with ``records`` under the package at ``tree`` (a subprocess)."""
    import subprocess
    import sys

    script = (
        "import json, sys\n"
        "import sb3_pmc.filters.mixture as m; print(m.__file__)\n"
        "from sb3_pmc.paper.filter_fits import plan_fits, plan_jobs\n"
        "from sb3_pmc.fit_filter import DEFAULT_CONF\n"
        "jobs = plan_jobs(DEFAULT_CONF, ['random'], [0], 1, [], budget=0.01, models=('pmc', 'fc', 'lstm'))\n"
        f"todo, reused = plan_fits(jobs, {data_dirs!r}, 'ckpt', {str(records)!r})\n"
        "print(json.dumps({'todo': [j.name for j, _, _ in todo], 'reused': reused}))\n"
    )
    env = {"PYTHONPATH": f"{tree}:{tree / 'envs'}", "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tree)
    assert done.returncode == 0, done.stderr
    assert f"{tree}/sb3_pmc" in done.stdout.splitlines()[-2]  # that package, not this one
    return json.loads(done.stdout.splitlines()[-1])


def _tree_with(tmp_path, edit: tuple[str, str] | None) -> Path:
    """A copy of the package (``sb3_pmc`` and ``envs``) with ``edit`` made to filters/mixture.py."""
    import shutil

    tree = tmp_path / "tree"
    shutil.copytree(REPO / "sb3_pmc", tree / "sb3_pmc", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "envs", tree / "envs", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copytree(REPO / "zoo_configs", tree / "zoo_configs")
    if edit is not None:
        path = tree / "sb3_pmc" / "filters" / "mixture.py"
        text = path.read_text()
        assert text.count(edit[0]) == 1, "the test's edit no longer applies to filters/mixture.py"
        path.write_text(text.replace(edit[0], edit[1]))
    return tree


def test_a_refactor_of_the_filters_keeps_every_record_and_a_change_refits(probe_data, tmp_path):
    from sb3_pmc.paper.filter_fit_keys import code_fingerprint

    dirs = {"random": (str(probe_data / "random_train"), str(probe_data / "random_test"))}
    jobs, records = _probe_jobs(), tmp_path / "records"
    _write_records(records, dirs, jobs, filter_fits.job_keys(jobs, dirs))
    names = [f"random/{j.name}" for j in jobs]
    assert filter_fits.plan_fits(jobs, dirs, tmp_path / "ckpt", records) == ([], names)
    refactored = _tree_with(tmp_path / "a", REFACTOR)
    # the old key (the syntax trees) would refit all of them; the behaviour key keeps them
    assert code_fingerprint() != _fingerprint_in(refactored)
    assert _plan_in_tree(refactored, dirs, records) == {"todo": [], "reused": names}
    changed = _tree_with(tmp_path / "b", CHANGE)
    assert _plan_in_tree(changed, dirs, records) == {"todo": [j.name for j in jobs], "reused": []}


def _fingerprint_in(tree: Path) -> str:
    import ast
    import hashlib

    from sb3_pmc.paper import filter_fit_keys

    digest = hashlib.sha256()
    for module in filter_fit_keys._FINGERPRINT_MODULES:
        tree_ = filter_fit_keys._strip_docstrings(
            ast.parse((tree / "sb3_pmc/filters" / f"{module}.py").read_text())
        )
        digest.update(module.encode() + b"\0" + ast.dump(tree_).encode() + b"\0")
    return digest.hexdigest()


def test_the_behaviour_fingerprint_is_deterministic_and_follows_the_fit(probe_data):
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters.probe import behaviour_fingerprint, probe_dataset

    probe = probe_dataset(load_dataset(probe_data / "random_train"))
    assert sorted(set(probe["episode"])) == [1, 2, 3, 4] and probe["t"].max() == 31
    job, fc = _probe_jobs()[:2]
    fp = behaviour_fingerprint(job.arch, job.config, job.seed, probe)
    assert fp == behaviour_fingerprint(job.arch, dict(job.config), job.seed, probe)
    others = [
        behaviour_fingerprint(job.arch, job.config, 1, probe),
        behaviour_fingerprint(job.arch, {**job.config, "lr": job.config["lr"] * 2}, job.seed, probe),
        behaviour_fingerprint(job.arch, {**job.config, "weight_decay": 0.5}, job.seed, probe),
        behaviour_fingerprint(
            job.arch, {**job.config, "hparams": {**job.config["hparams"], "hidden": 8}}, 0, probe
        ),
        behaviour_fingerprint(fc.arch, fc.config, fc.seed, probe),
    ]
    assert len({fp, *others}) == 1 + len(others)


def test_migrate_keys_moves_records_of_the_old_keys_and_leaves_the_others(probe_data, tmp_path, capsys):
    from sb3_pmc import filter_records
    from sb3_pmc.data.dataset import load_dataset
    from sb3_pmc.filters.probe import behaviour_fingerprint, probe_dataset
    from sb3_pmc.paper.filter_fit_keys import (
        behaviour1_job_key,
        code_fingerprint,
        legacy_job_key,
        migrate_keys,
    )

    dirs = {"random": (str(probe_data / "random_train"), str(probe_data / "random_test"))}
    jobs, records = _probe_jobs(), tmp_path / "records"
    assert len(jobs) == 4
    shas = [load_dataset(p).metadata["data_sha256"] for p in dirs["random"]]
    probe = probe_dataset(load_dataset(dirs["random"][0]))
    exact = [behaviour_fingerprint(j.arch, j.config, j.seed, probe) for j in jobs]
    old = [
        legacy_job_key(jobs[0], *shas, code_fingerprint()),  # the code-text key of today's code
        behaviour1_job_key(jobs[1], *shas, exact[1]),  # behaviour-1, as this machine rounds
        behaviour1_job_key(jobs[2], *shas, "another machine's rounding"),
        legacy_job_key(jobs[3], *shas, "another code"),  # fitted by code that is not today's
    ]
    _write_records(records, dirs, jobs, old, behaviours=[None] * len(jobs))
    paths = [filter_fits.record_path(records, j) for j in jobs]
    before = [p.read_text() for p in paths]
    names = [f"random/{j.name}" for j in jobs]
    kept, stale = sorted(names[:2]), sorted(names[2:])  # the outcomes list the records in file order
    (records / "random" / "broken.json").write_text("{")
    dry = migrate_keys(records, dirs, dry_run=True)
    assert dry["migrated"] == kept and dry["stale"] == stale and dry["unreadable"] == ["random/broken"]
    assert [p.read_text() for p in paths] == before  # a dry run writes nothing
    done = migrate_keys(records, dirs)
    assert done == dry
    keys, behaviours = filter_fits.job_keys(jobs, dirs), filter_fits.job_behaviours(jobs, dirs)
    for i, (path, text) in enumerate(zip(paths, before, strict=True)):
        # today's key and behaviour added where it was accepted, nothing else changed
        want = {**json.loads(text), "key": keys[i], "behaviour": behaviours[i]} if i < 2 else json.loads(text)
        assert json.loads(path.read_text()) == want
    assert migrate_keys(records, dirs)["current"] == kept
    filter_records.main(["--records", str(records), "--data", str(probe_data)])
    out = capsys.readouterr().out
    assert f"2 reused (their job's key, a behaviour that today's code matches): {', '.join(kept)}" in out
    assert f"2 would be fitted again (another key or behaviour): {', '.join(stale)}" in out


def test_the_behaviour1_key_is_the_key_of_that_format(probe_data):
    """Records of format behaviour-1 were keyed by the job, its data and the exact hash."""
    from sb3_pmc.common.records import payload_key
    from sb3_pmc.paper.filter_fit_keys import behaviour1_job_key

    job = _probe_jobs()[0]
    payload = {"format": "behaviour-1", "arch": job.arch, "config": job.config, "seed": job.seed,
               "train_sha256": "a", "test_sha256": "b", "behaviour": "c"}  # fmt: skip
    assert behaviour1_job_key(job, "a", "b", "c") == payload_key(payload)


def test_a_behaviour_that_differs_by_rounding_matches_and_a_change_of_the_maths_does_not(probe_data):
    """Another CPU kind rounds the probe's numbers differently in the last bits: emulated by
    moving the probe's inputs by one float32 ulp. A 0.1% change of the Gaussians' density
    must still refit."""
    import sb3_pmc.filters.mixture as mixture
    from sb3_pmc.data.dataset import Dataset, load_dataset
    from sb3_pmc.filters.probe import (
        BEHAVIOUR_RTOL,
        behaviour_difference,
        behaviour_match,
        behaviour_summary,
        probe_dataset,
        probe_outputs,
    )  # fmt: skip

    probe = probe_dataset(load_dataset(probe_data / "random_train"))
    arrays = dict(probe.arrays)
    rng = np.random.default_rng(0)
    for name in ("detection_fields", "observations"):
        a = np.asarray(arrays[name], dtype=np.float32)
        arrays[name] = (a * (1 + rng.choice([-1.0, 1.0], a.shape) * 1.2e-7)).astype(np.float32)
    nudged = Dataset(arrays, dict(probe.metadata))
    change = mixture.component_log_prob

    def changed(m, y):
        return change(m, y) * 1.001

    for job in _probe_jobs():
        today = behaviour_summary(probe_outputs(job.arch, job.config, job.seed, probe))
        rounded = behaviour_summary(probe_outputs(job.arch, job.config, job.seed, nudged))
        assert (
            behaviour_match(today, rounded) and 0 < behaviour_difference(today, rounded) < BEHAVIOUR_RTOL / 5
        )
        mixture.component_log_prob = changed
        try:
            other = behaviour_summary(probe_outputs(job.arch, job.config, job.seed, probe))
        finally:
            mixture.component_log_prob = change
        assert behaviour_difference(today, other) > 5 * BEHAVIOUR_RTOL, job.name
        assert not behaviour_match(today, other) and not behaviour_match(today, None)


def test_a_behaviour_summary_refuses_another_shape_or_exact_output():
    from sb3_pmc.filters.probe import behaviour_difference, behaviour_summary

    base = [("epochs", [2, 2, 10, 3]), ("stop", "max_epochs"), ("ll", np.linspace(0.0, 1.0, 9))]
    summary = behaviour_summary(base)
    assert behaviour_difference(summary, behaviour_summary(base)) == 0.0
    for other in (
        [("epochs", [1, 2, 10, 3]), *base[1:]],
        [base[0], ("stop", "patience"), base[2]],
        [*base[:2], ("ll", np.linspace(0.0, 1.0, 10))],
        [*base[:2], ("ll", np.r_[np.linspace(0.0, 1.0, 8), np.nan])],
        base[:2],
    ):
        assert behaviour_difference(summary, behaviour_summary(other)) == float("inf")
    assert behaviour_difference(summary, {"format": "other"}) == float("inf")


def test_split_by_time_since_detection_bins_every_row_once():
    dt = np.array([0, 0, 1, 5, 6, 20, 21, 400])
    scores = {"ll": np.arange(8, dtype=float), "ade": np.ones(8)}
    split = split_by_time_since_detection(scores, dt)
    assert {b: v["n_rows"] for b, v in split.items()} == {"0": 2, "1-5": 2, "6-20": 2, "21+": 2}
    np.testing.assert_allclose([split[b]["ll"] for b in split], [0.5, 2.5, 4.5, 6.5])
    assert sum(v["share"] for v in split.values()) == pytest.approx(1.0)


@pytest.mark.slow
def test_bench_train_reports_throughput(tmp_path, capsys):
    bench_command.main(["train", "--env-steps", "200", "--threads", "1", "--out", str(tmp_path / "t.json")])
    out = capsys.readouterr().out
    assert "env steps/s" in out and "one gradient update" in out
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["train"]["learn_env_steps_per_s"] > 0 and data["provenance"]["command"]
    assert data["train"]["compact_critic_update_ms"] > 0 and "compact critic" in out
    assert data["train"]["shared_trunk_update_ms"] > 0 and "shared critic trunk" in out


def test_bench_train_times_a_block_without_a_filter(tmp_path, capsys):
    from sb3_pmc.paper.train_bench import bench_train, print_train

    result = bench_train(env_steps=64, threads=1, block="FugitiveEscape-v0-BaseObs", update_repeats=1)
    # one rollout of 64 env steps (8 copies x 8 VecEnv steps), 2 gradient steps after it
    assert (result["block"], result["variant"], result["updates_during_learn"]) == (
        "FugitiveEscape-v0-BaseObs",
        "base",
        2,
    )
    print_train(result)
    assert capsys.readouterr().out.startswith(
        "MADDPG, base observations (FugitiveEscape-v0-BaseObs), 8 env copies"
    )
    with pytest.raises(SystemExit) as exit_info:
        bench_command.main(
            ["train", "--block", "FugitiveEscape-v0-BaseObs", "--filter", str(tmp_path / "p.pt")]
        )
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"python -m sb3_pmc.bench: error: --filter {tmp_path / 'p.pt'}: block FugitiveEscape-v0-BaseObs "
        "has no filter (its variant is not filter)"
    )
