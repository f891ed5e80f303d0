"""What a worker of ``python -m sb3_pmc.train --optimize`` writes when it ends: every trial
as CSV, the best trial's config block, a study page and the study's pictures (see
:mod:`sb3_pmc.zoo.optimize`)."""

from __future__ import annotations

import csv
import io
import os
import shlex
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from sb3_pmc.common.provenance import comment_header, provenance, write_text
from sb3_pmc.common.report import provenance_lines
from sb3_pmc.zoo.storage import redact_argv


def trials_csv(study: Any) -> str:
    """Every trial of ``study`` as CSV: number, state, value, params, user attributes, and
    the intermediate values (``step:value`` pairs)."""
    trials = study.get_trials(deepcopy=False)
    params = sorted({k for t in trials for k in t.params})
    attrs = sorted({k for t in trials for k in t.user_attrs})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "number",
            "state",
            "value",
            "duration_s",
            *params,
            *(f"user_attrs_{a}" for a in attrs),
            "intermediate",
        ]
    )
    for t in trials:
        duration = (
            (t.datetime_complete - t.datetime_start).total_seconds()
            if t.datetime_complete and t.datetime_start
            else ""
        )
        w.writerow(
            [
                t.number,
                t.state.name,
                "" if t.value is None else t.value,
                duration,
                *(t.params.get(k, "") for k in params),
                *(t.user_attrs.get(a, "") for a in attrs),
                " ".join(f"{s}:{v:.6g}" for s, v in sorted(t.intermediate_values.items())),
            ]
        )
    return buf.getvalue()


def best_block(study: Any, argv: Sequence[str], sampler: Callable[[Any], dict[str, Any]]) -> tuple[str, dict]:
    """The best trial's config block: ``(block name, validated hyperparameters)``, the base
    block (``-conf``, ``--algo`` preset, ``-params``) with the trial's values."""
    import optuna

    from sb3_pmc.zoo.experiment import ExperimentManager

    best = study.best_trial
    overrides = sampler(optuna.trial.FixedTrial(best.params))
    manager = ExperimentManager(argv, overrides=overrides, flags={"n_timesteps": None})
    return manager.name, manager.hp


def write_study_outputs(
    study: Any,
    out_dir: str | os.PathLike,
    argv: Sequence[str],
    sampler: Callable[[Any], dict[str, Any]],
    plots: bool = True,
) -> list[Path]:
    """``report_<study>.csv``, ``best_<study>.yml`` and the PNGs (see the module docstring).

    :return: the files written.
    """
    from optuna.trial import TrialState

    out_dir = Path(out_dir)
    name = study.study_name
    prov = provenance()
    prov["command"] = shlex.join(redact_argv(shlex.split(prov["command"])))
    written = [write_text(out_dir / f"report_{name}.csv", comment_header(prov) + trials_csv(study))]
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if complete:
        block_name, hp = best_block(study, argv, sampler)
        best = study.best_trial
        header = comment_header(prov) + (
            f"# the best trial of study {name!r}: trial {best.number}, validation detection rate "
            f"{best.value:.4f} at {best.user_attrs.get('n_timesteps', '?')} env steps\n"
            f"# train it: python -m sb3_pmc.train --env {block_name} -conf best_{name}.yml\n"
        )
        text = header + yaml.safe_dump({block_name: hp}, sort_keys=True, default_flow_style=None)
        written.append(write_text(out_dir / f"best_{name}.yml", text))
    pictures = study_plots(study, out_dir) if plots and complete else []
    written += pictures
    written.append(write_text(out_dir / f"study_{name}.md", study_markdown(study, prov, pictures)))
    return written


def study_markdown(study: Any, prov: dict[str, str], pictures: Sequence[Path] = ()) -> str:
    """A page on ``study``: provenance, trial counts, the ten best trials, the pictures."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    counts = {
        s.name: sum(t.state == s for t in trials) for s in TrialState if any(t.state == s for t in trials)
    }
    lines = [
        f"# Optuna study `{study.study_name}`",
        "",
        *provenance_lines(prov, date_label="Written (UTC)"),
        "",
        "Objective: the detection rate on the validation episodes at the trial's last evaluation "
        "(maximised; never Table 3's evaluation seeds).",
        "",
        "Trials: " + ", ".join(f"{n} {k.lower()}" for k, n in counts.items()) + ".",
        "",
    ]
    done = sorted((t for t in trials if t.state == TrialState.COMPLETE), key=lambda t: t.value, reverse=True)
    if done:
        params = sorted({k for t in done for k in t.params})
        lines += [
            "The ten best trials:",
            "",
            "| trial | value | " + " | ".join(params) + " |",
            "|---|---|" + "---|" * len(params),
        ]
        for t in done[:10]:
            cells = [_fmt_param(t.params.get(k, "")) for k in params]
            lines.append(f"| {t.number} | {t.value:.4f} | " + " | ".join(cells) + " |")
        lines += ["", f"The best trial's block: `best_{study.study_name}.yml`.", ""]
    lines += [f"![{p.stem}]({p.name})" for p in pictures]
    return "\n".join(lines) + "\n"


def _fmt_param(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def study_plots(study: Any, out_dir: str | os.PathLike) -> list[Path]:
    """The optimisation history, parameter importances (2+ complete trials) and
    intermediate values of ``study`` as PNGs (``<plot>_<study>.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from optuna.trial import TrialState
    from optuna.visualization import matplotlib as ovm

    from sb3_pmc.common.provenance import atomic_write_bytes

    target = "validation detection rate"
    plots = {
        "optimization_history": lambda s: ovm.plot_optimization_history(s, target_name=target),
        "intermediate_values": ovm.plot_intermediate_values,
    }
    if len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))) >= 2:
        # PED-ANOVA: Optuna's own importance evaluator (the default fANOVA needs scikit-learn)
        def importances(s: Any) -> Any:
            return ovm.plot_param_importances(
                s, evaluator=optuna.importance.PedAnovaImportanceEvaluator(), target_name=target
            )

        plots["param_importances"] = importances
    written = []
    for plot, fn in plots.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            try:
                ax = fn(study)
            except (ValueError, RuntimeError) as err:  # e.g. importances of a constant value
                warnings.warn(f"{plot}: not drawn ({err})", stacklevel=2)
                continue
        fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
        fig.set_size_inches(8, 5)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        written.append(atomic_write_bytes(Path(out_dir) / f"{plot}_{study.study_name}.png", buf.getvalue()))
    return written
