"""Training from a fresh clone: the README's journey 1 and its sweep commands run in a folder
with no ``data/`` (the shipped ``pretrained/pmc_heuristic.pt`` stands in for the missing
``data/filters/pmc_heuristic.pt``, logged and recorded), and a filter that is not shipped is
refused with the commands that make it (``collect``, then ``fit_filter``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import torch as th
import yaml
from optuna.trial import TrialState

import sb3_pmc
from sb3_pmc.common.safe_load import load_maddpg
from sb3_pmc.train import ConfigError
from sb3_pmc.train import main as train_main
from sb3_pmc.zoo.experiment import ExperimentManager

#: the checkout under test (its sb3_pmc, zoo_configs/ and pretrained/)
ROOT = Path(sb3_pmc.__file__).resolve().parents[1]
SHIPPED = ROOT / "pretrained" / "pmc_heuristic.pt"
#: fast settings on top of the README's commands (the block's filter and variant unchanged)
FAST = ["--eval-freq", "-1", "-params", "n_envs:2", "policy_kwargs.net_arch:[8]"]


def train_cli(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``python -m sb3_pmc.train ARGS`` in ``cwd`` (this checkout on the path, as installed)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "envs")])}
    return subprocess.run(
        [sys.executable, "-m", "sb3_pmc.train", *args], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip


def test_the_shipped_filter_is_the_model_cards(tmp_path, monkeypatch):
    from sb3_pmc.zoo.config import shipped_fallback, shipped_filter

    assert shipped_filter() == SHIPPED
    monkeypatch.chdir(tmp_path)
    for path in (
        "data/filters/pmc_heuristic.pt",
        "./data/filters/pmc_heuristic.pt",
        "data/x/../filters/pmc_heuristic.pt",
    ):
        assert shipped_fallback(path) == SHIPPED
    # only the default fitting path of the shipped file, only while it is missing
    for path in (
        "data/filters/fc_random.pt",
        "elsewhere/pmc_heuristic.pt",
        str(tmp_path / "pmc_heuristic.pt"),
    ):
        assert shipped_fallback(path) is None
    (tmp_path / "data" / "filters").mkdir(parents=True)
    (tmp_path / "data" / "filters" / "pmc_heuristic.pt").write_bytes(b"mine")
    assert shipped_fallback("data/filters/pmc_heuristic.pt") is None


def test_journey_1_trains_in_a_folder_without_data_and_resumes_with_the_same_filter(tmp_path):
    # README journey 1, second line, as written (-tb left out, -n short, tiny nets)
    run = train_cli(
        tmp_path, "--algo", "maddpg", "--env", "FugitiveEscape-v0", "--variant", "PMC-Heu", "-f", "logs",
        "--seed", "1000", "-n", "64", *FAST,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert not (tmp_path / "data").exists()
    note = next(line for line in run.stdout.splitlines() if line.startswith("filter_checkpoint"))
    assert note.startswith(
        f"filter_checkpoint data/filters/pmc_heuristic.pt not found (relative to {tmp_path}): using the "
        f"shipped {SHIPPED} (recorded in config.yml;"
    )
    run_dir = tmp_path / "logs" / "maddpg" / "FugitiveEscape-v0-PMC-Heu_1"
    params = run_dir / "FugitiveEscape-v0-PMC-Heu"
    config = yaml.safe_load((params / "config.yml").read_text())
    assert config["policy_kwargs"]["features_extractor"] == {
        "variant": "filter",
        "filter_checkpoint": str(SHIPPED),
    }
    described = yaml.safe_load((params / "sb3_kwargs.yml").read_text())
    assert described["policy_kwargs"]["features_extractor_kwargs"]["filter_checkpoint"] == str(SHIPPED)
    # the model's filter is the shipped one, weight for weight
    model = load_maddpg(run_dir / "FugitiveEscape-v0-PMC-Heu.zip", device="cpu")
    shipped = th.load(SHIPPED, map_location="cpu", weights_only=True)["state_dict"]
    inside = model.policy.actor.features_extractor.filter.state_dict()
    assert set(inside) == set(shipped)
    for key, value in shipped.items():
        assert th.equal(inside[key], value), key
    # third line of journey 1: --resume, from the run's own config.yml
    again = train_cli(tmp_path, "--variant", "PMC-Heu", "-f", "logs", "--resume", "-n", "128")
    assert again.returncode == 0, again.stderr[-3000:]
    assert (
        "Resuming" in again.stdout
        and not (tmp_path / "logs" / "maddpg" / "FugitiveEscape-v0-PMC-Heu_2").exists()
    )


def test_the_default_block_trains_in_a_folder_without_data(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_dir = train_main(
        ["-f", "logs", "--seed", "1000", "-n", "32", *FAST, "--verbose", "0", "--no-progress"]
    )
    config = yaml.safe_load((run_dir / "FugitiveEscape-v0" / "config.yml").read_text())
    assert config["policy_kwargs"]["features_extractor"]["filter_checkpoint"] == str(SHIPPED)
    assert (tmp_path / run_dir / "FugitiveEscape-v0.zip").is_file()


@pytest.mark.parametrize(
    ("variant", "checkpoint", "arch", "policy"),
    [
        ("FC-Random", "data/filters/fc_random.pt", "fc", "random"),
        ("FC-Heu", "data/filters/fc_heuristic.pt", "fc", "heuristic"),
        ("PMC-Random", "data/filters/pmc_random.pt", "pmc", "random"),
    ],
)
def test_a_filter_that_is_not_shipped_is_refused_with_collect_and_fit(
    tmp_path, monkeypatch, variant, checkpoint, arch, policy
):
    from sb3_pmc.zoo import config

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as err:
        ExperimentManager(["--variant", variant, "-f", "logs", "--seed", "1000"])
    collect = f"python -m sb3_pmc.collect --policy {policy} --episodes 300 --seed 0 --out data/{policy}_train"
    fit = f"python -m sb3_pmc.fit_filter --model {arch} --data data/{policy}_train --out {checkpoint}"
    assert str(err.value) == (
        f"{ROOT / 'zoo_configs' / 'maddpg.yml'} [FugitiveEscape-v0-{variant}]: "
        f"'policy_kwargs.features_extractor.filter_checkpoint': no filter checkpoint at {checkpoint!r} "
        f"(relative paths are from {tmp_path}); make it with: {collect} && {fit}"
    )
    assert not (tmp_path / "logs").exists()  # refused before anything is built or written
    # with the dataset collected, only the fit is left to do
    (tmp_path / "data" / f"{policy}_train").mkdir(parents=True)
    assert config.make_filter_command(checkpoint) == fit


def test_the_readme_sweep_trains_its_trial_with_the_shipped_filter(tmp_path, monkeypatch):
    # README "Sweeps and several machines", one machine, with a short -n and tiny settings
    monkeypatch.chdir(tmp_path)
    train_main(
        ["--algo", "maddpg", "--env", "FugitiveEscape-v0", "--optimize", "-n", "64", "--max-total-trials", "1",
         "--n-evaluations", "1", "--sampler", "tpe", "--pruner", "median", "--study-name", "pmc-heu",
         "--optimization-log-path", "logs/sweep", "-f", "logs", "--eval-episodes", "1", "--no-optim-plots",
         "--verbose", "0", "--seed", "1000", "-params", "n_envs:2", "learning_starts:16",
        ]
    )  # fmt: skip
    study = optuna.load_study(study_name="pmc-heu", storage=f"sqlite:///{tmp_path / 'logs' / 'optuna.db'}")
    assert [t.state for t in study.get_trials()] == [TrialState.COMPLETE]
    config = tmp_path / "logs" / "sweep" / "trial_0" / "FugitiveEscape-v0" / "config.yml"
    assert yaml.safe_load(config.read_text())["policy_kwargs"]["features_extractor"][
        "filter_checkpoint"
    ] == str(SHIPPED)
