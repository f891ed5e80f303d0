"""Fitting the observation filter during MADDPG training (``MADDPG(online_filter=...)``).

The authors refine their filter during MARL on the true evader positions; the design card
asks for a frozen pretrained filter, which stays the default. With ``online_filter`` set,
:class:`OnlineFilterLearner` keeps a trainable copy of the filter of the policy's features
extractors and, at every ``train()`` call of MADDPG, takes ``gradient_steps`` steps of the
filter's own loss (its mixture NLL, :meth:`sb3_pmc.filters.base.BaseFilter.training_loss`)
on pairs from the replay buffer: an agent's next observation (its detection fields) and
the true evader position then, divided by the map size (the replay buffer keeps it with
``store_evader_position``; it is never part of an observation). It has its own Adam
optimiser. After its steps it copies the weights into the frozen filter of every extractor
(actor, critic and their targets), in place, so:

- actors and critics read its output as before, and no RL gradient reaches it (the
  extractors run the filter under ``torch.no_grad()`` on buffers, not parameters);
- the weights travel in the policy's state dict, so ``save`` / ``load`` (and the safe
  loader) bring the fitted filter back. The learner's Adam moments are not saved: training
  a loaded model further restarts them, as for the actor and critic of a shipped zip.

Two starts: the pretrained checkpoint (``filter_init: checkpoint``, the extractor's default),
or random weights of the same architecture (``filter_init: random``: no warm-start data at
all).

**Rehearsal** (``rehearsal``: a filter dataset folder, e.g. the warm-start data
``data/heuristic_train``; a departure from the authors, who fit on the buffer alone): a share
``rehearsal_fraction`` of every batch is drawn from that dataset's rows (their detection
fields and true positions), the rest from the buffer, so the filter keeps what it was
fitted on while it learns the team's own states. Refined on the buffer alone at the offline
learning rate, it forgot faster than the buffer taught it (``results/online_filter.md``).
The dataset must have the filter's observation layout.

**Acceptance** (``accept_every``: a number of learner steps, 0 = off; a departure, in the
spirit of the authors' target copy of the filter): the trainable copy becomes the filter the
extractors read only when a check says it is better. Every ``accept_every`` steps the
candidate and the deployed filter are scored (mixture NLL) on ``accept_rows`` held-out own
states, every :data:`HOLDOUT`-th step slot of the replay buffer, which the learner never
trains on; with ``rehearsal``, also on the warm-start data's held-out episodes (a tenth,
:data:`WARM_VAL_FRACTION`, never rehearsed). The candidate is deployed if it beats the
deployed filter on the own states and is no worse than the starting filter on the
warm-start episodes; otherwise the extractors keep what they have while the candidate
trains on. So the filter the team reads only changes for one that is better on held-out own
states and not worse than its start on held-out episodes of the data it came from.

The learner imports no filter or env module: it works on any extractor with
``trainable_filter()``, ``load_filter_weights()`` and ``map_size``
(:class:`sb3_pmc.features.extractors.FilterFeaturesExtractor`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import torch as th
from torch import nn

#: the options of ``online_filter`` and their defaults (the filter fits' own: zoo_configs/filters.yml)
DEFAULTS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "batch_size": 128,
    "gradient_steps": 1,
    "weight_decay": 1e-4,
    "max_grad_norm": 1.0,
    "rehearsal": None,
    "rehearsal_fraction": 0.5,
    "accept_every": 0,
    "accept_rows": 4096,
}
#: with acceptance, every HOLDOUT-th step slot of the buffer is the own states' validation split
HOLDOUT = 10
#: ... and this share of the rehearsal dataset's episodes its warm-start validation split
WARM_VAL_FRACTION = 0.1


def check_options(options: dict[str, Any] | None) -> dict[str, Any] | None:
    """``options`` completed with :data:`DEFAULTS` (``None`` stays ``None``: frozen filter).

    :raises ValueError: an unknown key or a value out of range, named.
    """
    if options is None:
        return None
    if not isinstance(options, dict):
        raise ValueError(f"online_filter must be a mapping of options or None, got {options!r}")
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"online_filter: unknown option(s) {unknown}; known: {sorted(DEFAULTS)}")
    out = {**DEFAULTS, **options}
    for key in ("batch_size", "gradient_steps", "accept_rows"):
        if isinstance(out[key], bool) or not isinstance(out[key], int) or out[key] < 1:
            raise ValueError(f"online_filter.{key} must be an int >= 1, got {out[key]!r}")
    v = out["accept_every"]
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"online_filter.accept_every must be an int >= 0 (0: off), got {v!r}")
    for key, low_open in (("learning_rate", True), ("weight_decay", False)):
        v = out[key]
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not math.isfinite(v)
            or v < 0
            or (low_open and v == 0)
        ):
            raise ValueError(f"online_filter.{key} must be a number {'>' if low_open else '>='} 0, got {v!r}")
    v = out["max_grad_norm"]
    if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not v > 0):
        raise ValueError(f"online_filter.max_grad_norm must be a number > 0 or None, got {v!r}")
    if out["rehearsal"] is not None and not (isinstance(out["rehearsal"], str) and out["rehearsal"]):
        raise ValueError(
            f"online_filter.rehearsal must be a dataset folder or None, got {out['rehearsal']!r}"
        )
    v = out["rehearsal_fraction"]
    if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < 1:
        raise ValueError(f"online_filter.rehearsal_fraction must be a number in (0, 1), got {v!r}")
    return out


def filter_extractors(policy: nn.Module) -> list[nn.Module]:
    """The features extractors of ``policy`` that hold a filter (each module once)."""
    found, seen = [], set()
    for module in policy.modules():
        if (
            hasattr(module, "trainable_filter")
            and hasattr(module, "load_filter_weights")
            and id(module) not in seen
        ):
            seen.add(id(module))
            found.append(module)
    return found


class OnlineFilterLearner:
    """A trainable copy of the extractors' filter, fitted on the replay buffer.

    :param extractors: the extractors whose filter it fits (the first one's weights start it).
    :param options: :func:`check_options`'s output.
    :param device: the policy's device.
    """

    def __init__(self, extractors: Sequence[nn.Module], options: dict[str, Any], device: th.device) -> None:
        if not extractors:
            raise ValueError(
                "online_filter fits the filter of the features extractor, and this policy has none "
                "(use the 'filter' variant)"
            )
        self.extractors = list(extractors)
        self.options = dict(options)
        self.map_size = float(self.extractors[0].map_size)
        self.model = self.extractors[0].trainable_filter().to(device)
        self.optimizer = th.optim.Adam(
            self.model.parameters(),
            lr=self.options["learning_rate"],
            weight_decay=self.options["weight_decay"],
        )
        self.rehearsal = self.warm_val = None
        self.gated = self.options["accept_every"] > 0
        if self.options["rehearsal"] is not None:
            rows = rehearsal_rows(self.options["rehearsal"], self.model, device, self.gated)
            self.rehearsal, self.warm_val = rows[:2], rows[2:] or None
        self.steps = self.checks = self.accepted = 0
        self.last_check: dict[str, float] = {}
        self.deployed = self.start_warm_nll = None
        if self.gated:
            # what the extractors read; the candidate (self.model) replaces it on acceptance
            self.deployed = copy.deepcopy(self.model).eval()
            if self.warm_val is not None:
                self.start_warm_nll = self.nll(self.deployed, *self.warm_val)
        self.sync()

    def sync(self) -> None:
        """Copy the deployed weights (the fitted ones, without acceptance) into every
        extractor's frozen filter."""
        source = self.model if self.deployed is None else self.deployed
        for extractor in self.extractors:
            extractor.load_filter_weights(source)

    def step(self, replay_buffer: Any) -> float:
        """``gradient_steps`` steps on batches of ``replay_buffer``; return the mean NLL.
        With acceptance, every ``accept_every``-th call ends with :meth:`check`."""
        nlls = []
        self.model.train()
        for _ in range(self.options["gradient_steps"]):
            x, y = self.batch(replay_buffer)
            loss, nll = self.model.training_loss(x, y)
            self.optimizer.zero_grad()
            loss.backward()
            if self.options["max_grad_norm"] is not None:
                th.nn.utils.clip_grad_norm_(self.model.parameters(), self.options["max_grad_norm"])
            self.optimizer.step()
            nlls.append(float(nll.detach()))
        self.steps += 1
        if not self.gated:
            self.sync()
        elif self.steps % self.options["accept_every"] == 0:
            self.check(replay_buffer)
        return sum(nlls) / len(nlls)

    @staticmethod
    @th.no_grad()
    def nll(model: nn.Module, x: th.Tensor, y: th.Tensor) -> float:
        """The mean mixture NLL of ``model`` (in eval mode) on rows ``x`` with truths ``y``."""
        was_training = model.training
        model.eval()
        try:
            return float(model.training_loss(x, y)[1])
        finally:
            model.train(was_training)

    def check(self, replay_buffer: Any) -> bool:
        """Deploy the candidate if it beats the deployed filter on held-out own states and is
        no worse than the start on the warm-start validation episodes; return whether it was.
        Before the buffer holds a held-out slot nothing is checked."""
        try:
            obs, evader = replay_buffer.sample_filter_batch(
                self.options["accept_rows"], holdout=HOLDOUT, held_out=True
            )
        except ValueError:
            return False
        x, y = self.model.fields.of(obs), evader / self.map_size
        self.checks += 1
        # the check's margins, logged by MADDPG: LL gained on the own states over the deployed
        # filter, and on the warm-start episodes over the start (both must be > 0 / >= 0)
        own_gain = self.nll(self.deployed, x, y) - self.nll(self.model, x, y)
        self.last_check = {"own_gain": own_gain}
        better = own_gain > 0
        if self.warm_val is not None:
            warm_gain = self.start_warm_nll - self.nll(self.model, *self.warm_val)
            self.last_check["warm_gain"] = warm_gain
            better = better and warm_gain >= 0
        if better:
            self.deployed.load_state_dict(self.model.state_dict())
            self.accepted += 1
            self.sync()
        return better

    def batch(self, replay_buffer: Any) -> tuple[th.Tensor, th.Tensor]:
        """One batch ``(detection fields, true position in map units)``: from the buffer, or
        with ``rehearsal`` its share from the rehearsal rows and the rest from the buffer."""
        size = self.options["batch_size"]
        n_old = (
            0 if self.rehearsal is None else min(size - 1, round(self.options["rehearsal_fraction"] * size))
        )
        obs, evader = replay_buffer.sample_filter_batch(size - n_old, holdout=HOLDOUT if self.gated else 0)
        x, y = self.model.fields.of(obs), evader / self.map_size
        if n_old:
            fields, positions = self.rehearsal
            rows = th.randint(len(positions), (n_old,), device=positions.device)
            x, y = th.cat([x, fields[rows]]), th.cat([y, positions[rows]])
        return x, y


def rehearsal_rows(
    folder: str, model: nn.Module, device: th.device, hold_out: bool = False
) -> tuple[th.Tensor, ...]:
    """The detection fields and true positions (map units) of a filter dataset's rows;
    with ``hold_out``, those of its training episodes and then those of its validation
    episodes (:data:`WARM_VAL_FRACTION` of them, drawn with seed 0, whole episodes).

    :param folder: a dataset folder (``python -m sb3_pmc.collect``).
    :param model: the filter they train (its layout must be the dataset's).
    :param hold_out: split off the validation episodes.
    :raises ValueError: another observation layout (the fields would mean something else).
    """
    import numpy as np

    from sb3_pmc.data.dataset import load_dataset

    data = load_dataset(folder)
    if data.layout != model.layout:
        raise ValueError(
            f"online_filter.rehearsal {folder}: its observation layout {data.layout!r} is not the filter's "
            f"{model.layout!r}; collect it on the env the filter reads"
        )
    fields = th.as_tensor(np.asarray(data["detection_fields"], dtype=np.float32), device=device)
    positions = th.as_tensor(np.asarray(data["evader_position"], dtype=np.float32), device=device)
    if not hold_out:
        return fields, positions
    episodes = data.episodes
    if len(episodes) < 2:
        raise ValueError(
            f"online_filter.rehearsal {folder}: acceptance holds out whole episodes and it has {len(episodes)}"
        )
    n_val = max(1, round(WARM_VAL_FRACTION * len(episodes)))
    val = np.isin(data["episode"], np.random.default_rng(0).choice(episodes, size=n_val, replace=False))
    train, held = th.as_tensor(np.flatnonzero(~val)), th.as_tensor(np.flatnonzero(val))
    return fields[train], positions[train], fields[held], positions[held]
