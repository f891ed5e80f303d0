"""Where a trained team falls short of a scripted one: ``python -m sb3_pmc.diagnose MODEL.zip``.

Runs :mod:`sb3_pmc.evaluation.diagnostics` on the same episodes (validation seeds
``sb3_pmc.zoo.callbacks.VALIDATION_SEED + i`` by default) for the model and the team it is
compared with (``--against``, the heuristic by default): the contact profile of both (the
filter-confidence split uses the model's filter for both, so the bins mean the same), the
lead override of both, and for the model the swap gap (its parties sent to the filter's
heaviest Gaussian) and the critics' alignment with that Gaussian. Prints a table, the two
teams side by side, and with ``--out`` writes everything as JSON with its provenance.
"""

from __future__ import annotations

import time
from typing import Any

from fugitive_escape.config import FugitiveConfig
from sb3_pmc.evaluation import diagnostics as dg
from sb3_pmc.evaluation.evaluation import resolve_team


def _fmt(value: Any, kind: str = "f") -> str:
    if value is None:
        return "-"
    if kind == "%":
        return f"{100 * value:.0f}%"
    if kind == "+":
        return f"{value:+.3f}"
    return f"{value:.2f}" if abs(value) >= 10 else f"{value:.3f}"


def _bin_label(b: dict[str, Any], unit: str) -> str:
    hi = "inf" if b["high"] is None else f"{b['high']:g}"
    return f"{b['low']:g}-{hi} {unit}"


def diagnose(
    model_spec: str,
    against: str = "heuristic",
    n_episodes: int = 30,
    seed: int = dg.DEFAULT_SEED,
    env_kwargs: dict[str, Any] | None = None,
    team_seed: int = 0,
    batch: int = 10,
    n_states: int = 256,
    progress: bool = True,
) -> dict[str, Any]:
    """Every diagnostic of the model and of the team it is compared with, on the same episodes.

    :param model_spec: the model's path (``.zip``; any spec of
        :func:`sb3_pmc.evaluation.evaluation.resolve_team`).
    :param against: the other team's spec (``heuristic``, ``eed``, another model...).
    :param n_episodes: episodes.
    :param seed: first episode seed.
    :param env_kwargs: env arguments.
    :param team_seed: seed of a scripted team's own randomness.
    :param batch: episodes side by side.
    :param n_states: states for the critic alignment.
    :param progress: progress bars.
    :return: ``{"model": {...}, "against": {...}}``, each with ``label``, ``spec``,
        ``contact`` (:func:`~sb3_pmc.evaluation.diagnostics.contact_profile`), ``lead_override``
        (:func:`~sb3_pmc.evaluation.diagnostics.lead_override_gain`); the model also ``swap``
        (:func:`~sb3_pmc.evaluation.diagnostics.swap_gap`) and ``critic``
        (:func:`~sb3_pmc.evaluation.diagnostics.critic_action_alignment`) when it has a filter; and
        ``seconds`` per part.
    """
    config = FugitiveConfig.from_kwargs(**(env_kwargs or {}))
    label, model = resolve_team(model_spec, config, team_seed)
    other_label, other = resolve_team(against, config, team_seed)
    filt = dg.policy_filter(model)
    common = {
        "n_episodes": n_episodes,
        "seed": seed,
        "env_kwargs": env_kwargs,
        "batch": batch,
        "progress": progress,
    }
    seconds: dict[str, float] = {}
    out: dict[str, Any] = {}
    for key, (name, spec, team) in {
        "model": (label, model_spec, model),
        "against": (other_label, against, other),
    }.items():
        start = time.perf_counter()
        contact = dg.contact_profile(team, filt=filt, desc=f"{name}: contact", **common)
        lead = dg.lead_override_gain(team, baseline=contact["episodes"], **common)
        out[key] = {"label": name, "spec": spec, "contact": contact, "lead_override": lead}
        seconds[f"{key}_contact_and_lead"] = time.perf_counter() - start
    if filt is not None:
        start = time.perf_counter()
        out["model"]["swap"] = dg.swap_gap(model, baseline=out["model"]["contact"]["episodes"], **common)
        seconds["swap"] = time.perf_counter() - start
        start = time.perf_counter()
        out["model"]["critic"] = dg.critic_action_alignment(model, n_states, seed, env_kwargs)
        seconds["critic"] = time.perf_counter() - start
    out["seconds"] = seconds
    return out


class _Rows:
    """The table's rows, ``(name, model's value, other team's value)``; a section has no values."""

    def __init__(self, m: dict[str, Any], a: dict[str, Any]) -> None:
        self.m, self.a = m, a
        self.rows: list[tuple[str, str, str]] = []

    def row(self, name: str, get, kind: str = "f") -> None:
        def safe(side: dict[str, Any]) -> Any:
            try:
                return get(side)
            except (KeyError, IndexError, TypeError):
                return None

        self.rows.append((name, _fmt(safe(self.m), kind), _fmt(safe(self.a), kind)))

    def section(self, name: str) -> None:
        self.rows.append((name, "", ""))


def format_table(result: dict[str, Any]) -> str:
    """The terminal table: one line per diagnostic, the model and the other team side by side."""
    m, a = result["model"], result["against"]
    width = max(14, len(m["label"]) + 2, len(a["label"]) + 2)
    t = _Rows(m, a)
    _distance_rows(t)
    _detector_and_contact_rows(t)
    _mode_and_confidence_rows(t)
    _lead_swap_and_critic_rows(t)
    rows = t.rows
    name_w = max(len(n) for n, x, y in rows if x or y) + 2  # section titles may run over
    head = f"{'':<{name_w}}{m['label']:>{width}}{a['label']:>{width}}"
    lines = [head, "-" * len(head)]
    lines += [f"{n:<{name_w}}{x:>{width}}{y:>{width}}" if x or y else n for n, x, y in rows]
    return "\n".join(lines)


def _distance_rows(t: _Rows) -> None:
    """The detection rate, the nearest searcher's distance over its r100 and P(detect | it)."""
    t.row("detection rate", lambda s: s["contact"]["detection_rate"])
    t.section("nearest active searcher, distance / its r100")
    t.row("  median", lambda s: s["contact"]["nearest_over_r100"]["median"])
    t.row("  share < 1 (certain)", lambda s: s["contact"]["nearest_over_r100"]["share_below_1"], "%")
    t.row("  share 1-3", lambda s: s["contact"]["nearest_over_r100"]["share_1_to_3"], "%")
    t.row("  share > 3 (no chance)", lambda s: s["contact"]["nearest_over_r100"]["share_above_3"], "%")
    t.row("  best searcher's ratio, median", lambda s: s["contact"]["best_over_r100"]["median"])
    t.section("P(detect | nearest d / r100)")
    for i, b in enumerate(t.m["contact"]["detection_by_nearest_over_r100"]):
        t.row(
            f"  {_bin_label(b, 'r100')}",
            lambda s, i=i: s["contact"]["detection_by_nearest_over_r100"][i]["detection_rate"],
        )


def _detector_and_contact_rows(t: _Rows) -> None:
    """Who detects, and how contact is lost and regained."""
    t.section("detections (of steps anyone detected)")
    for who in ("party", "helicopter", "camera", "camera_only"):
        t.row(
            f"  by {who.replace('_', ' ')}",
            lambda s, w=who: s["contact"]["detectors"]["share_of_detections"][w],
            "%",
        )
    t.row(
        "helicopter detects, airborne steps",
        lambda s: s["contact"]["detectors"]["helicopter_rate_airborne"],
        "%",
    )
    t.section("contact")
    t.row("  losses per episode", lambda s: s["contact"]["contact"]["losses_per_episode"])
    t.row("  median steps to re-detect", lambda s: s["contact"]["contact"]["median_steps_to_redetect"])
    t.row("  mean steps to re-detect", lambda s: s["contact"]["contact"]["mean_steps_to_redetect"])
    t.row("  never re-detected per episode", lambda s: s["contact"]["contact"]["unrecovered_per_episode"])


def _mode_and_confidence_rows(t: _Rows) -> None:
    """By the evader's mode, and by the model filter's top weight (when they were measured)."""
    m, a = t.m, t.a
    modes = sorted(set(m["contact"].get("evader_modes", {})) | set(a["contact"].get("evader_modes", {})))
    if modes:
        t.section("evader mode: share of steps / detection rate")
        for mode in modes:
            t.row(
                f"  {mode}: share", lambda s, x=mode: s["contact"]["evader_modes"][x]["share_of_steps"], "%"
            )
            t.row(
                f"  {mode}: detection rate",
                lambda s, x=mode: s["contact"]["evader_modes"][x]["detection_rate"],
            )
    if "detection_by_confidence" in m["contact"]:
        t.section("detection rate by the model filter's top weight (share of steps)")
        for i, b in enumerate(m["contact"]["detection_by_confidence"]):
            t.rows.append(
                (
                    f"  {_bin_label(b, '')}".rstrip(),
                    *(
                        f"{_fmt(s['contact']['detection_by_confidence'][i]['detection_rate'])} "
                        f"({_fmt(s['contact']['detection_by_confidence'][i]['share_of_steps'], '%')})"
                        if "detection_by_confidence" in s["contact"]
                        else "-"
                        for s in (m, a)
                    ),
                )
            )


def _lead_swap_and_critic_rows(t: _Rows) -> None:
    """The lead override of both; the model's swap gap and critic alignment (with a filter)."""
    m = t.m
    t.section(f"lead override (<= {m['lead_override']['radius']:g} cells of a detection <= "
              f"{m['lead_override']['max_age']} step old)")  # fmt: skip
    t.row("  detection rate overridden", lambda s: s["lead_override"]["overridden"]["detection_rate"])
    t.row("  gain", lambda s: s["lead_override"]["gain"], "+")
    t.row("  actions replaced", lambda s: s["lead_override"]["overridden"]["replaced_share"], "%")
    if "swap" in m:
        t.section(f"swap: {', '.join(m['swap']['agents'])} -> full speed to the top Gaussian")
        t.row("  detection rate swapped", lambda s: s["swap"]["swapped"]["detection_rate"])
        t.row("  swap gap (swapped - as is)", lambda s: s["swap"]["gap"], "+")
        t.row("  its paired std. error", lambda s: s["swap"]["gap_se"])
    if "critic" in m:
        t.section(
            f"party critics vs the top Gaussian ({m['critic']['n_states']} states, {m['critic']['source']})"
        )
        t.row("  cos(dQ_i/da_i, to Gaussian), mean", lambda s: s["critic"]["cosine_mean"], "+")
        t.row("  cos > 0", lambda s: s["critic"]["cosine_positive_share"], "%")
        t.row("  cos(actor action, to Gaussian), mean", lambda s: s["critic"]["actor_cosine_mean"], "+")
        t.row("  Q(actor) > Q(top Gaussian)", lambda s: s["critic"]["share_actor_preferred"], "%")
