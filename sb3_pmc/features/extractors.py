"""The searchers' observation variants as SB3 features extractors, with the frozen filter.

One class per variant (:data:`EXTRACTORS`, on :class:`ObservationFeaturesExtractor`) turns a
searcher's raw observation ``(B, D)`` (the env's :class:`fugitive_escape.ObservationLayout`)
into the features of one of the paper's observation variants:

- ``"base"`` (:class:`BaseObsFeaturesExtractor`): the base observation only
  (``layout.base_slice``; every detection field dropped);
- ``"detections"`` (:class:`DetectionsFeaturesExtractor`): the base observation, then ``last_detection`` (t, x, y, vx, vy),
  ``previous_detection`` (t, x, y, vx, vy) and ``time_since_detection`` (11 numbers); the
  spec's trailing "t" is the current time, already in the base as ``time``, so it is not
  repeated; ``evader_start`` is not appended;
- ``"filter"`` (:class:`FilterFeaturesExtractor`): the base observation, then for each of the filter's ``K`` Gaussians, sorted
  by weight (largest first), ``(lambda_i, mu_x - own_x, mu_y - own_y, sigma_x, sigma_y)``
  (``5 K`` = 40 numbers for the published 8 Gaussians; positions in [0, 1] map units).

Two options of the ``"filter"`` variant depart from the paper on purpose (off by default;
see docs/design.md, "Observations that let the actor lead"):

- ``append_last_detection=True`` appends the team's last detection record
  ``(t, x, y, vx, vy)`` and ``time_since_detection`` (6 numbers): the evader's last known
  velocity, which the Gaussians (an estimate of the current position) do not carry, so an
  actor can aim where the evader will be when detection is checked;
- ``offset_unit=U`` (cells) gives the Gaussians' offsets and sigmas as
  ``tanh(cells / U)`` instead of map units (where one cell is ``1 / map_size`` = 4e-4, so
  the last cells of an approach are invisible to a small network), and the appended
  record's ``(x, y)`` relative to the searcher, in the same units (0 while there is no
  detection yet); with ``offset_squash="radial"`` an offset ``v`` becomes
  ``v / |v| * tanh(|v| / U)`` instead (its direction kept at any distance: per component,
  every offset beyond a few ``U`` reads as a diagonal; the sigmas stay per component).

A third option, ``prior_action="top_gaussian"`` (with ``agent_speeds``, each agent's top
speed in cells per step in identity order), appends the action of the scripted
PMC(Heu)+Highest-Prob rule for the row's searcher: toward the filter's most probable
Gaussian's mean, at most full speed, landing on it when within reach (2 numbers, last).
:class:`sb3_pmc.maddpg.policies.MultiAgentActor` then acts residually: its network's output
is added to this prior action (a departure: residual policy learning on a scripted prior).

**Several evaders** (an env with ``n_evaders = E > 1``, observation layout
``fugitive-escape-obs-2``; a departure: the paper has one evader). The filter is the
one-evader filter: its checkpoint is accepted when its layout is the env layout's
:meth:`~fugitive_escape.ObservationLayout.single_evader_layout` (the one-evader layout of
the same team, map and scales; any other layout is refused), and it runs on each evader's
:meth:`~fugitive_escape.ObservationLayout.single_evader_view` (the E views batched into one
filter call). The features are, in order: the base fields of the multi layout
(``layout.base_slice``, with its E ``detected_now`` numbers), then for each evader in
evader order its ``5 K`` Gaussian features (as above: sorted by weight, offsets relative to
the searcher, in ``offset_unit`` if given), then with ``append_last_detection`` one block of
6 numbers per evader (its ``last_detection_<e>`` and ``time_since_detection_<e>``), then the
prior action (2 numbers). So ``base + E (5 K + 6 [option]) + 2 [prior]``: the
PMC-Heu-Bounded block's options (8 Gaussians) give 70 features for one evader, 117 for two,
164 for three. Feature names say the evader (``e1.g0.lambda``, ``last_detection_1.x``). The
compact critic input likewise carries every evader's mixture and records, and with
``offset_unit`` every agent's offsets to every evader's top Gaussian and last detection.
With several evaders the prior action first splits the team: each row holds every
searcher's position (its own, and the others' offsets in ``possible_agents`` order), from
which it computes :func:`sb3_pmc.common.assignment.assign` (the cheapest *balanced* split,
each evader followed by ``floor(N / E)`` or ``ceil(N / E)`` searchers) of the distances in
cells from every searcher to every evader's top-Gaussian mean; every row computes the same
split. The row's searcher then steers toward the top-Gaussian mean of the evader the split
gives it, by the one-evader rule above (:meth:`FilterFeaturesExtractor.evader_assignment`).
One evader builds exactly the extractor of before (features, names, critic input, saved
kwargs: ``tests/test_extractor_multi_evader.py``). Fitting the filter online
(``online_filter``) is for one evader only.

The filter is trained offline and frozen here: it runs under ``torch.no_grad()``, always in
eval mode (whatever ``.train()`` SB3 calls), and its weights are kept as *buffers*, not
parameters. That last point matters: SB3's target networks are updated with
``polyak_update(net.parameters(), target.parameters(), tau)``, which rewrites every
parameter in place, ``requires_grad`` or not, so frozen parameters in the target copies
drift by rounding (1 ulp per few updates). Buffers are in ``state_dict()`` (the SB3 zip
carries the weights) but in no optimiser and no Polyak update.

SB3's ``Algo.load`` rebuilds the policy with the saved keyword arguments *before* loading
the state dicts, possibly where the ``.pt`` checkpoint no longer exists. Build the keyword
arguments with :func:`filter_features_kwargs`: they carry the filter's architecture
(``filter_spec``), so the extractor can be rebuilt without the file and its weights come
back from the zip::

    policy_kwargs = dict(
        features_extractor_class=FilterFeaturesExtractor,
        features_extractor_kwargs=filter_features_kwargs("pmc.pt", layout=env.layout),
    )
"""

from __future__ import annotations

import inspect
import os
import warnings
from copy import deepcopy
from typing import Any

import gymnasium
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from fugitive_escape.observation import (
    BASE_FIELDS,
    DETECTION_RECORD,
    RECORD_POSITION,
    ObservationLayout,
    record_exists,
    record_position,
)
from sb3_pmc.common.assignment import assign
from sb3_pmc.filters import FILTERS, BaseFilter, FilterCheckpointError, UnfinishedFitError, load_filter
from sb3_pmc.filters.base import CHECKPOINT_FORMAT, upgrade_spec

VARIANTS: tuple[str, ...] = ("base", "detections", "filter")
# What the "detections" variant appends to the base observation, in this order
DETECTION_VARIANT_FIELDS: tuple[str, ...] = ("last_detection", "previous_detection", "time_since_detection")
GAUSSIAN_FEATURES: tuple[str, ...] = ("lambda", "dmu_x", "dmu_y", "sigma_x", "sigma_y")
# What append_last_detection adds after the Gaussians, in this order
LAST_DETECTION_FIELDS: tuple[str, ...] = ("last_detection", "time_since_detection")
#: where the filter's weights come from: its checkpoint (or spec), or random (the
#: architecture only: no warm-start data, for online fitting)
FILTER_INITS: tuple[str, ...] = ("checkpoint", "random")
#: how offsets in ``offset_unit`` are squashed: each component by tanh (the default), or
#: the vector's length by tanh, its direction kept (``offset_squash``)
OFFSET_SQUASHES = ("component", "radial")
#: scripted actions an extractor can append for a residual actor (``prior_action``)
PRIOR_ACTIONS: tuple[str, ...] = ("top_gaussian",)


def _as_layout(layout: ObservationLayout | dict) -> ObservationLayout:
    return layout if isinstance(layout, ObservationLayout) else ObservationLayout.from_dict(layout)


def _several_evaders_mismatch(found: ObservationLayout, layout: ObservationLayout, what: str) -> str:
    """The message refusing a filter recorded with layout ``found`` on an env of several
    evaders (``layout``), whose filter must read :meth:`ObservationLayout.single_evader_view`."""
    mine, theirs = found.to_dict(), layout.single_evader_layout().to_dict()
    differ = ", ".join(
        f"{k}: filter {mine.get(k)!r}, view {theirs.get(k)!r}"
        for k in sorted(set(mine) | set(theirs))
        if k != "fields" and mine.get(k) != theirs.get(k)
    )
    return (
        f"{what} was recorded with observation layout {found!r}, but the env has {layout.n_evaders} "
        f"evaders and its filter reads each evader's one-evader view, layout "
        f"{layout.single_evader_layout()!r} ({differ or 'fields differ'}); fit the filter on the "
        "one-evader env of the same team, map and scales (n_evaders=1)"
    )


def _load_filter_for(checkpoint: str | os.PathLike, layout: ObservationLayout | None) -> BaseFilter:
    """The checkpoint's filter, refused unless it reads ``layout``'s observations: its own
    layout, or with several evaders the one-evader layout of each evader's view."""
    if layout is None or layout.n_evaders == 1:
        return load_filter(checkpoint, expected_layout=layout)
    model = load_filter(checkpoint)
    if model.layout != layout.single_evader_layout():
        raise FilterCheckpointError(
            _several_evaders_mismatch(model.layout, layout, f"filter checkpoint {checkpoint!r}")
        )
    return model


def _check_one_evader(variant: str, layout: ObservationLayout) -> None:
    """Refuse a variant that reads one evader's detection fields on an env of several."""
    if layout.n_evaders > 1:
        raise ValueError(
            f"the {variant!r} observation variant reads one evader's detection fields; this env has "
            f"{layout.n_evaders} evaders (use the 'filter' variant, which reads each evader's, or 'base')"
        )


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"unknown observation variant {variant!r}; variants are {', '.join(VARIANTS)}")


def filter_spec_of(model: BaseFilter, with_weights: bool = False) -> dict[str, Any]:
    """What rebuilds ``model``'s architecture: ``{"format", "arch", "hparams", "layout"}``
    (plain types). A spec without ``"format"`` (SB3 zips saved before filter checkpoint
    format 2) is rebuilt as that format's architecture (:func:`sb3_pmc.filters.base.upgrade_spec`).

    :param model: a filter.
    :param with_weights: add its ``"state_dict"`` too (tensors: keep it out of SB3's
        ``policy_kwargs``, the zip carries the weights anyway).
    """
    spec: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "arch": model.arch,
        "hparams": dict(model.hparams),
        "layout": model.layout.to_dict(),
    }
    if with_weights:
        spec["state_dict"] = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return spec


def filter_features_kwargs(
    checkpoint_path: str | os.PathLike,
    variant: str = "filter",
    layout: ObservationLayout | dict | None = None,
    append_last_detection: bool = False,
    offset_unit: float | None = None,
    prior_action: str | None = None,
    agent_speeds: list[float] | None = None,
    filter_init: str = "checkpoint",
    offset_squash: str | None = None,
) -> dict[str, Any]:
    """The ``features_extractor_kwargs`` for a filter checkpoint, loadable without the file.

    Reads the checkpoint once and returns ``{"variant", "layout", "filter_checkpoint",
    "filter_spec": {"arch", "hparams", "layout"}}`` (no weights in the spec: the SB3 zip
    carries them), so ``TD3.load`` / ``MADDPG.load`` work in a fresh process after the
    ``.pt`` file is gone.

    :param checkpoint_path: the filter checkpoint (:meth:`BaseFilter.save`).
    :param variant: the observation variant (``"filter"`` normally; the others ignore the
        filter but take its layout).
    :param layout: the env's observation layout; when given, a checkpoint recorded with
        another layout is refused (:class:`FilterCheckpointError`; with several evaders the
        checkpoint's must be the one-evader layout of each evader's view, see the module
        docstring, and the kwargs' ``layout`` is the env's). Without it the layout
        is the checkpoint's, and only the observation size is checked against the env.
    :param append_last_detection: see :class:`FilterFeaturesExtractor` (a departure).
    :param offset_unit: see :class:`FilterFeaturesExtractor` (a departure).
    :param prior_action: see :class:`FilterFeaturesExtractor` (a departure).
    :param agent_speeds: with ``prior_action``: each agent's top speed, identity order.
    :param filter_init: ``"random"``: the checkpoint's architecture with random weights (see
        :class:`FilterFeaturesExtractor`).
    :param offset_squash: with ``offset_unit``: see :class:`FilterFeaturesExtractor`.
    :raises FileNotFoundError: no such checkpoint.
    :raises FilterCheckpointError: corrupt file, or a layout other than ``layout``.
    :raises ValueError: an option outside the ``"filter"`` variant, or a bad ``offset_unit``.
    """
    _check_variant(variant)
    options = _lead_options(
        variant, append_last_detection, offset_unit, prior_action, agent_speeds, offset_squash
    )
    expected = None if layout is None else _as_layout(layout)
    if filter_init not in FILTER_INITS:
        raise ValueError(f"filter_init must be one of {', '.join(FILTER_INITS)}, got {filter_init!r}")
    if filter_init != "checkpoint" and variant != "filter":
        raise ValueError(f"filter_init is an option of the 'filter' variant, not {variant!r}")
    model = _load_filter_for(checkpoint_path, expected)
    spec = filter_spec_of(model)
    return {
        "variant": variant,
        # several evaders: the env's layout (the filter's is the one-evader view of it)
        "layout": spec["layout"] if expected is None or expected.n_evaders == 1 else expected.to_dict(),
        "filter_checkpoint": os.fspath(checkpoint_path),
        "filter_spec": spec,
        **options,
        **({"filter_init": filter_init} if filter_init != "checkpoint" else {}),
    }


def _lead_options(
    variant: str,
    append_last_detection: bool,
    offset_unit: float | None,
    prior_action: str | None = None,
    agent_speeds: list[float] | tuple[float, ...] | None = None,
    offset_squash: str | None = None,
) -> dict[str, Any]:
    """The non-default lead options as extractor kwargs (none: the paper's extractor, whose
    kwargs and saved zips stay exactly as before)."""
    if not isinstance(append_last_detection, bool):
        raise ValueError(f"append_last_detection must be true or false, got {append_last_detection!r}")
    if offset_unit is not None and (
        isinstance(offset_unit, bool) or not isinstance(offset_unit, int | float) or not offset_unit > 0
    ):
        raise ValueError(f"offset_unit must be a positive number of cells or None, got {offset_unit!r}")
    options: dict[str, Any] = {}
    if append_last_detection:
        options["append_last_detection"] = True
    if offset_unit is not None:
        options["offset_unit"] = float(offset_unit)
    if offset_squash not in (None, *OFFSET_SQUASHES):
        raise ValueError(
            f"offset_squash must be one of {', '.join(OFFSET_SQUASHES)} or None, got {offset_squash!r}"
        )
    if offset_squash not in (None, "component"):
        if offset_unit is None:
            raise ValueError(
                f"offset_squash {offset_squash!r} needs offset_unit (it squashes offsets in those units)"
            )
        options["offset_squash"] = offset_squash
    if prior_action is not None:
        if prior_action not in PRIOR_ACTIONS:
            raise ValueError(
                f"prior_action must be one of {', '.join(PRIOR_ACTIONS)} or None, got {prior_action!r}"
            )
        speeds = list(agent_speeds or [])
        if not speeds or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in speeds
        ):
            raise ValueError(
                f"prior_action needs agent_speeds: each agent's top speed (cells per step, > 0), got {agent_speeds!r}"
            )
        options["prior_action"] = prior_action
        options["agent_speeds"] = [float(v) for v in speeds]
    elif agent_speeds is not None:
        raise ValueError("agent_speeds is only used with prior_action")
    if options and variant != "filter":
        raise ValueError(f"{', '.join(options)} only apply to the 'filter' variant, not {variant!r}")
    return options


def observation_variant_kwargs(
    variant: str,
    layout: ObservationLayout | dict,
    checkpoint: str | os.PathLike | None = None,
    append_last_detection: bool = False,
    offset_unit: float | None = None,
    prior_action: str | None = None,
    agent_speeds: list[float] | None = None,
    filter_init: str = "checkpoint",
    offset_squash: str | None = None,
) -> dict[str, Any]:
    """``features_extractor_kwargs`` for any variant (what training configs call).

    :param variant: ``"base"``, ``"detections"`` or ``"filter"``.
    :param layout: the env's observation layout.
    :param checkpoint: the filter checkpoint; required for ``"filter"``, ignored otherwise.
    :param append_last_detection: ``"filter"`` only, see :class:`FilterFeaturesExtractor`.
    :param offset_unit: ``"filter"`` only, see :class:`FilterFeaturesExtractor`.
    :param prior_action: ``"filter"`` only, see :class:`FilterFeaturesExtractor`.
    :param agent_speeds: with ``prior_action``: each agent's top speed, identity order.
    :param filter_init: ``"filter"`` only, see :class:`FilterFeaturesExtractor`.
    :param offset_squash: ``"filter"`` only, see :class:`FilterFeaturesExtractor`.
    :raises ValueError: an unknown variant, ``"filter"`` without a checkpoint, or an option
        of another variant.
    """
    _check_variant(variant)
    if variant == "filter":
        if checkpoint is None:
            raise ValueError('the "filter" observation variant needs a filter checkpoint')
        return filter_features_kwargs(
            checkpoint,
            variant,
            layout=layout,
            append_last_detection=append_last_detection,
            offset_unit=offset_unit,
            prior_action=prior_action,
            agent_speeds=agent_speeds,
            filter_init=filter_init,
            offset_squash=offset_squash,
        )
    _lead_options(variant, append_last_detection, offset_unit, prior_action, agent_speeds, offset_squash)
    if filter_init != "checkpoint":
        raise ValueError(f"filter_init is an option of the 'filter' variant, not {variant!r}")
    if variant == "detections":
        _check_one_evader(variant, _as_layout(layout))
    return {"variant": variant, "layout": _as_layout(layout).to_dict()}


def _freeze_as_buffers(module: nn.Module) -> list[str]:
    """Turn every parameter of ``module`` into a persistent buffer of the same name.

    Same ``state_dict`` keys and values, same forward; but no longer in ``.parameters()``,
    so no optimiser and no Polyak update of SB3 can touch them.

    :return: the dotted names of the former parameters.
    """
    names = []
    for prefix, sub in module.named_modules():
        for name, param in list(sub._parameters.items()):
            if param is None:
                continue
            del sub._parameters[name]
            sub.register_buffer(name, param.detach().requires_grad_(False), persistent=True)
            names.append(f"{prefix}.{name}" if prefix else name)
    return names


def _thaw(module: nn.Module, names: list[str]) -> nn.Module:
    """A copy of ``module`` whose buffers ``names`` (:func:`_freeze_as_buffers`'s) are
    parameters again (trainable; the original is untouched)."""
    copy = deepcopy(module)
    for dotted in names:
        prefix, _, name = dotted.rpartition(".")
        sub = copy.get_submodule(prefix) if prefix else copy
        value = sub._buffers.pop(name)
        sub.register_parameter(name, nn.Parameter(value.detach().clone()))
    return copy


def _resolve_layout(
    layout: dict | ObservationLayout | None,
    filter_spec: dict | None,
    filter_checkpoint: str | None,
    observation_space: gymnasium.spaces.Box,
    who: str,
) -> tuple[ObservationLayout, BaseFilter | None]:
    """The env's layout (or, without one, the filter's), checked against the observation
    space; and the checkpoint when it had to be read for its layout."""
    loaded: BaseFilter | None = None
    if layout is None:
        if filter_spec is not None:
            layout = filter_spec["layout"]
        elif filter_checkpoint is not None and os.path.exists(filter_checkpoint):
            loaded = load_filter(filter_checkpoint)
            layout = loaded.layout
        else:
            raise ValueError(
                f"{who} needs the env's observation layout: pass layout=env.layout.to_dict(), or "
                "build the kwargs with sb3_pmc.features.extractors.filter_features_kwargs / "
                "observation_variant_kwargs"
            )
    lay = _as_layout(layout)
    shape = tuple(observation_space.shape or ())
    if shape != (lay.size,):
        raise ValueError(
            f"the observation space has shape {shape} but the observation layout has "
            f"{lay.size} values per observation ({lay!r}); pass the env's layout"
        )
    return lay, loaded


class ObservationFeaturesExtractor(BaseFeaturesExtractor):
    """What every observation variant's extractor shares: the env's layout, the base
    observation, joint features and the compact critic input's shared fields.

    A subclass per variant (:data:`EXTRACTORS`) sets :attr:`variant` and appends its own
    features after the base observation.

    :param observation_space: the searcher's flat ``Box`` observation space.
    :param layout: the env's observation layout (checked against ``observation_space``).
    :param features_dim: the number of features.
    """

    #: the observation variant (``features_extractor.variant`` in the YAML)
    variant: str = ""
    # options only the filter variant has: the same attributes on every variant, so that
    # policies can ask any extractor (``filter`` is set per instance: a class attribute
    # would hide the submodule nn.Module keeps elsewhere)
    append_last_detection: bool = False
    offset_unit: float | None = None
    offset_squash: str | None = None
    prior_action: str | None = None
    agent_speeds: list[float] | None = None
    _offset_scale: float | None = None

    def __init__(self, observation_space: gymnasium.spaces.Box, layout: ObservationLayout, features_dim: int):
        super().__init__(observation_space, features_dim)
        self.layout = layout
        self._own = layout["own_position"]
        self.filter: BaseFilter | None = None

    @classmethod
    def _check_own_variant(cls, variant: str | None) -> None:
        if variant is not None and variant != cls.variant:
            _check_variant(variant)
            raise ValueError(f"{cls.__name__} is the {cls.variant!r} variant, not {variant!r}")

    def forward_joint(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, A, features_dim)`` features of joint observations ``(B, A, D)`` (every agent
        of one env copy and step): :meth:`forward` of each row."""
        b, a, d = observations.shape
        return self(observations.reshape(b * a, d)).view(b, a, -1)

    def _base(self, observations: torch.Tensor) -> torch.Tensor:
        return observations[:, self.layout.base_slice]

    def critic_input_dim(self, n_agents: int) -> int:
        """Width of :meth:`critic_input` for ``n_agents`` agents."""
        lay = self.layout
        width = lay.fields["time"].size + lay.fields["known_hideouts"].size
        return width + n_agents * (lay.fields["own_position"].size + lay.fields["detected_now"].size)

    def critic_input(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, critic_input_dim)``: what a centralised critic needs of joint observations
        ``(B, A, D)``, each shared field once (a compact critic input).

        The concatenation of every agent's features repeats the shared fields A times
        (time, hideouts, the detections, the filter's mixture) and carries the constant
        identities and every position relative to every searcher; all of that is a linear
        function of: time, every agent's own position and ``detected_now``, the known
        hideouts in map coordinates and the variant's shared fields once (the mixture with
        its means in map coordinates), so a critic whose first layer is linear sees the
        same information.
        """
        lay = self.layout
        b = observations.shape[0]
        own = observations[:, :, self._own]  # (B, A, 2)
        hideouts = observations[:, 0, lay["known_hideouts"]].view(b, -1, 2) + own[:, :1]
        parts = [
            observations[:, 0, lay["time"]],
            own.flatten(1),
            observations[:, :, lay["detected_now"]].flatten(1),
            hideouts.flatten(1),
            *self._critic_parts(observations, own),
        ]
        return torch.cat(parts, dim=1)

    def _critic_parts(self, observations: torch.Tensor, own: torch.Tensor) -> list[torch.Tensor]:
        """The variant's own part of :meth:`critic_input`."""
        return []

    @property
    def prior_action_dim(self) -> int:
        """Width of the prior action at the end of the features (0 without ``prior_action``)."""
        return 0

    @property
    def feature_names(self) -> list[str]:
        """A name for each output feature, in order (``own_position[0]``, ``g0.lambda``...)."""
        lay = self.layout
        return [f"{n}[{i}]" for n in BASE_FIELDS for i in range(lay.fields[n].size)]


class BaseObsFeaturesExtractor(ObservationFeaturesExtractor):
    """The ``"base"`` variant: the base observation only (every detection field dropped).

    :param observation_space: the searcher's flat ``Box`` observation space.
    :param layout: the env's :meth:`ObservationLayout.to_dict` (or the layout itself);
        ``None`` takes the layout of ``filter_spec`` or of the checkpoint.
    :param variant: ``"base"`` or ``None`` (the key the YAML and older kwargs carry).
    :param filter_checkpoint: ignored but for its layout (kwargs of
        :func:`filter_features_kwargs` with ``variant="base"``).
    :param filter_spec: likewise.
    """

    variant = "base"

    def __init__(
        self,
        observation_space: gymnasium.spaces.Box,
        layout: dict | ObservationLayout | None = None,
        variant: str | None = None,
        filter_checkpoint: str | os.PathLike | None = None,
        filter_spec: dict | None = None,
    ) -> None:
        self._check_own_variant(variant)
        checkpoint = None if filter_checkpoint is None else os.fspath(filter_checkpoint)
        lay, _ = _resolve_layout(layout, filter_spec, checkpoint, observation_space, type(self).__name__)
        super().__init__(observation_space, lay, self._features_dim(lay))
        self.filter_checkpoint = checkpoint

    @staticmethod
    def _features_dim(lay: ObservationLayout) -> int:
        return lay.base_size

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, features_dim)`` features of ``(B, D)`` observations."""
        return self._base(observations)


class DetectionsFeaturesExtractor(BaseObsFeaturesExtractor):
    """The ``"detections"`` variant: the base observation, then ``last_detection``,
    ``previous_detection`` and ``time_since_detection`` (11 numbers).

    Takes the arguments of :class:`BaseObsFeaturesExtractor` (``variant``: ``"detections"``).
    """

    variant = "detections"

    @staticmethod
    def _features_dim(lay: ObservationLayout) -> int:
        _check_one_evader("detections", lay)
        return lay.base_size + sum(lay.fields[n].size for n in DETECTION_VARIANT_FIELDS)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, features_dim)`` features of ``(B, D)`` observations."""
        lay = self.layout
        return torch.cat(
            [self._base(observations)] + [observations[:, lay[n]] for n in DETECTION_VARIANT_FIELDS], 1
        )

    def critic_input_dim(self, n_agents: int) -> int:
        lay = self.layout
        return super().critic_input_dim(n_agents) + sum(lay.fields[n].size for n in DETECTION_VARIANT_FIELDS)

    def _critic_parts(self, observations: torch.Tensor, own: torch.Tensor) -> list[torch.Tensor]:
        return [observations[:, 0, self.layout[n]] for n in DETECTION_VARIANT_FIELDS]

    @property
    def feature_names(self) -> list[str]:
        names = super().feature_names
        for n in DETECTION_VARIANT_FIELDS:
            size = self.layout.fields[n].size
            names += [f"{n}.{p}" for p in DETECTION_RECORD] if size == len(DETECTION_RECORD) else [n]
        return names


class FilterFeaturesExtractor(ObservationFeaturesExtractor):
    """The ``"filter"`` variant, for any SB3 policy (``features_extractor_class``): the base
    observation, then the frozen filter's Gaussians (see the module docstring).

    Called with another ``variant`` (the kwargs of models saved before each variant had its
    class) it builds that variant's extractor (:data:`EXTRACTORS`) instead.

    :param observation_space: the searcher's flat ``Box`` observation space.
    :param layout: the env's :meth:`ObservationLayout.to_dict` (or the layout itself);
        ``None`` takes the layout of ``filter_spec`` or of the checkpoint. With several
        evaders the filter's layout is this one's one-evader layout (module docstring).
    :param variant: ``"filter"`` (or ``None``); another variant builds its own extractor.
    :param filter_checkpoint: the filter's ``.pt`` checkpoint.
    :param filter_spec: ``{"arch", "hparams", "layout"}`` and optionally ``"state_dict"``:
        what rebuilds the filter without the checkpoint (:func:`filter_features_kwargs`).
        Without weights in it, they come from ``filter_checkpoint`` when that file exists,
        else from a later ``load_state_dict`` (SB3's ``load``); a forward pass before
        either raises ``RuntimeError`` rather than using an untrained filter.
    :param append_last_detection: append the team's last detection record
        ``(t, x, y, vx, vy)`` and ``time_since_detection`` after the Gaussians (a departure
        from the paper: lets the actor lead the evader).
    :param offset_unit: give the Gaussians' offsets and sigmas (and the appended record's
        position, relative to the searcher) as ``tanh(cells / offset_unit)`` instead of map
        units (a departure; ``None``: map units).
    :param offset_squash: with ``offset_unit``: ``"component"`` (``None``, the default) as
        above, or ``"radial"``: an offset ``v`` (cells) becomes ``v / |v| * tanh(|v| /
        offset_unit)``, its direction kept at any distance (the sigmas stay per component).
    :param prior_action: ``"top_gaussian"`` appends the PMC(Heu)+Highest-Prob rule's action
        for the row's searcher (2 numbers, last), which makes
        :class:`~sb3_pmc.maddpg.policies.MultiAgentActor` residual (a departure).
    :param agent_speeds: with ``prior_action``: each agent's top speed in cells per step, in
        the order of the observation's identity one-hot.
    :param filter_init: ``"checkpoint"``: the filter's weights are the checkpoint's (or the
        spec's); ``"random"``: its architecture only, randomly initialised (no warm-start
        data; for :class:`sb3_pmc.maddpg.online_filter.OnlineFilterLearner`, which fits it
        during training and keeps every copy of the extractor in step).
    :raises ValueError: an unknown variant, no layout, an observation space whose shape
        is not the layout's, or an option of another variant.
    :raises FilterCheckpointError: a checkpoint or spec for another observation layout, or
        of a filter that does not read single observations.
    :raises FileNotFoundError: the checkpoint is absent and there is no ``filter_spec``.
    """

    variant = "filter"

    def __new__(cls, *args: Any, **kwargs: Any):
        if cls is FilterFeaturesExtractor:
            bound = inspect.signature(cls.__init__).bind(None, *args, **kwargs)
            bound.apply_defaults()
            a = bound.arguments
            if a["variant"] not in (None, "filter"):
                # the kwargs of a model saved before each variant had its class
                _check_variant(a["variant"])
                lead = (
                    "append_last_detection",
                    "offset_unit",
                    "prior_action",
                    "agent_speeds",
                    "offset_squash",
                )
                _lead_options(a["variant"], *(a[k] for k in lead))
                plain = ("observation_space", "layout", "variant", "filter_checkpoint", "filter_spec")
                return EXTRACTORS[a["variant"]](**{k: a[k] for k in plain})
        return super().__new__(cls)

    def __init__(
        self,
        observation_space: gymnasium.spaces.Box,
        layout: dict | ObservationLayout | None = None,
        variant: str | None = "filter",
        filter_checkpoint: str | os.PathLike | None = None,
        filter_spec: dict | None = None,
        append_last_detection: bool = False,
        offset_unit: float | None = None,
        prior_action: str | None = None,
        agent_speeds: list[float] | None = None,
        filter_init: str = "checkpoint",
        offset_squash: str | None = None,
    ) -> None:
        self._check_own_variant(variant)
        if filter_init not in FILTER_INITS:
            raise ValueError(f"filter_init must be one of {', '.join(FILTER_INITS)}, got {filter_init!r}")
        _lead_options(
            self.variant, append_last_detection, offset_unit, prior_action, agent_speeds, offset_squash
        )
        if filter_checkpoint is not None:
            filter_checkpoint = os.fspath(filter_checkpoint)
        lay, loaded = _resolve_layout(
            layout, filter_spec, filter_checkpoint, observation_space, "FilterFeaturesExtractor"
        )
        model, missing = self._build_filter(lay, filter_checkpoint, filter_spec, loaded)
        if filter_init == "random" and (filter_spec is None or "state_dict" not in filter_spec):
            model = self._filter_from_spec(filter_spec_of(model), lay)  # fresh weights
        # several evaders: every evader's Gaussians, then (an option) every evader's record
        n_evaders = lay.n_evaders
        features_dim = lay.base_size + n_evaders * len(GAUSSIAN_FEATURES) * model.n_gaussians
        if append_last_detection:
            features_dim += n_evaders * sum(model.layout.fields[n].size for n in LAST_DETECTION_FIELDS)
        if prior_action is not None:
            if len(agent_speeds) != lay.fields["identity"].size:
                raise ValueError(
                    f"agent_speeds has {len(agent_speeds)} values for the "
                    f"{lay.fields['identity'].size} agents of the observation's identity field"
                )
            features_dim += lay.fields["own_position"].size  # one action: as many as a position
        super().__init__(observation_space, lay, features_dim)
        self.n_evaders = n_evaders
        if n_evaders > 1:
            # (E, D1): the indices of each evader's one-evader view (not in the state dict)
            index = torch.as_tensor(np.stack([lay.single_evader_index(e) for e in range(n_evaders)]))
            self.register_buffer("_evader_index", index, persistent=False)
        self.filter_checkpoint = filter_checkpoint
        self.append_last_detection = append_last_detection
        self.offset_unit = None if offset_unit is None else float(offset_unit)
        # map units -> offset units (tanh argument)
        self._offset_scale = None if offset_unit is None else lay.map_size / float(offset_unit)
        self.offset_squash = None if offset_squash in (None, "component") else offset_squash
        self.prior_action = prior_action
        self.agent_speeds = None if agent_speeds is None else [float(v) for v in agent_speeds]
        # not in the state dict: rebuilt from the kwargs, so older zips load unchanged
        speeds = torch.tensor(self.agent_speeds or [], dtype=torch.float32)
        self.register_buffer("_agent_speeds", speeds, persistent=False)
        if filter_init == "random":
            # no warm-start data: the architecture only (for online fitting, which keeps
            # every copy of the extractor in step with the filter it fits)
            missing = ""
        self.filter_init = filter_init
        self._filter_weights_loaded = not missing
        self._no_weights_reason = missing
        self._filter_param_names = _freeze_as_buffers(model)
        self.filter = model.eval()

    # -- online fitting (sb3_pmc.maddpg.online_filter) -------------------------------------
    def trainable_filter(self) -> BaseFilter:
        """A copy of the filter with trainable parameters (this extractor's stays frozen).

        :raises ValueError: an env of several evaders (online fitting pairs an observation
            with one evader's position)."""
        if self.n_evaders > 1:
            raise ValueError(
                f"online_filter fits the filter on one evader's true position; this env has "
                f"{self.n_evaders} evaders (train with a frozen filter: leave online_filter unset)"
            )
        return _thaw(self.filter, self._filter_param_names).train()

    def load_filter_weights(self, source: nn.Module) -> None:
        """Copy ``source``'s weights (a :meth:`trainable_filter`) into this extractor's frozen
        filter, in place (no gradient, no new tensors: the optimisers never see them)."""
        with torch.no_grad():
            mine = self.filter.state_dict(keep_vars=True)
            for name, value in source.state_dict().items():
                mine[name].copy_(value)
        self._filter_weights_loaded = True

    def replace_filter(self, new: BaseFilter) -> None:
        """Read ``new`` instead of this extractor's filter (frozen, in eval mode): another
        fitted filter of the same observation layout and mixture size, so the features keep
        their meaning and width (evaluation with another filter; the policy's nets stay).

        :raises FilterCheckpointError: another layout, mixture size or input kind.
        """
        want = self.layout.single_evader_layout() if self.n_evaders > 1 else self.layout
        if new.input_kind != "detections":
            raise FilterCheckpointError(
                f"a {new.arch!r} filter reads windows of observations; the extractor needs a 'detections' filter"
            )
        if new.layout != want:
            raise FilterCheckpointError(
                f"the new filter's observation layout {new.layout!r} is not the extractor's {want!r}"
            )
        if new.n_gaussians != self.filter.n_gaussians:
            raise FilterCheckpointError(
                f"the new filter has {new.n_gaussians} Gaussians, the extractor's features are built "
                f"for {self.filter.n_gaussians}"
            )
        model = deepcopy(new)
        self._filter_param_names = _freeze_as_buffers(model)
        self.filter = model.eval()
        self._filter_weights_loaded = True

    @property
    def map_size(self) -> float:
        """Cells per map side (the filter's targets are positions / map size)."""
        return float(self.layout.map_size)

    # -- building ------------------------------------------------------------------------
    @classmethod
    def _build_filter(
        cls,
        layout: ObservationLayout,
        checkpoint: str | None,
        spec: dict | None,
        loaded: BaseFilter | None,
    ) -> tuple[BaseFilter, str]:
        """The filter, and why it has no weights yet (``""`` when it has them)."""
        if spec is None:
            if checkpoint is None:
                raise ValueError(
                    'the "filter" observation variant needs filter_checkpoint or filter_spec '
                    "(use sb3_pmc.features.extractors.filter_features_kwargs(checkpoint))"
                )
            if loaded is not None:
                return loaded, ""
            if not os.path.exists(checkpoint):
                raise FileNotFoundError(
                    f"filter checkpoint {checkpoint!r} does not exist, and no filter_spec was given "
                    "to rebuild the filter without it. Build features_extractor_kwargs with "
                    "sb3_pmc.features.extractors.filter_features_kwargs(checkpoint) while the file exists: "
                    "the saved model then carries the architecture and loads without the file"
                )
            return _load_filter_for(checkpoint, layout), ""

        model = cls._filter_from_spec(spec, layout)
        if "state_dict" in spec:
            model.load_state_dict(spec["state_dict"])
            return model, ""
        if checkpoint is None:
            return model, "filter_spec has no weights and there is no filter_checkpoint"
        if not os.path.exists(checkpoint):
            # SB3's load in a fresh process: the zip brings the weights
            return model, f"checkpoint {checkpoint!r} does not exist"
        try:
            from_file = loaded if loaded is not None else load_filter(checkpoint)
        except UnfinishedFitError:
            # a refit under way at that path: the weights come from the zip, as when it is gone
            return model, f"checkpoint {checkpoint!r} is from an unfinished fit"
        if filter_spec_of(from_file) == filter_spec_of(model):
            model.load_state_dict(from_file.state_dict())
            return model, ""
        # Seen when loading a saved model after the file was replaced by another filter: the
        # zip's weights fit the spec, so go on and expect them from there.
        warnings.warn(
            f"filter checkpoint {checkpoint!r} ({from_file.arch}, {from_file.hparams}) does not match "
            f"filter_spec ({model.arch}, {model.hparams}); its weights are not used, the filter "
            "expects them from the policy's state dict",
            stacklevel=3,
        )
        return model, f"checkpoint {checkpoint!r} does not match filter_spec"

    @staticmethod
    def _filter_from_spec(spec: dict, layout: ObservationLayout) -> BaseFilter:
        # a spec saved before format 2 records no format: its "pmc" is now "pmc_v1"
        arch, hparams = upgrade_spec(spec.get("arch"), spec.get("hparams"), spec.get("format"))
        if arch not in FILTERS:
            raise FilterCheckpointError(f"unknown filter architecture {arch!r}; known: {sorted(FILTERS)}")
        cls = FILTERS[arch]
        if cls.input_kind != "detections":
            raise FilterCheckpointError(
                f"a {arch!r} filter reads windows of the whole team's observations; the features "
                "extractor sees one observation at a time and needs a 'detections' filter (pmc, fc)"
            )
        spec_layout = _as_layout(spec["layout"])
        if layout.n_evaders > 1:
            # several evaders: the filter reads one evader's view at a time
            if spec_layout != layout.single_evader_layout():
                raise FilterCheckpointError(_several_evaders_mismatch(spec_layout, layout, "filter_spec"))
            return cls(spec_layout, **hparams)
        if spec_layout != layout:
            raise FilterCheckpointError(
                f"filter_spec was recorded with observation layout {spec_layout!r}, which does not "
                f"match the env's {layout!r}; retrain the filter for this env"
            )
        return cls(layout, **hparams)

    # -- nn.Module -----------------------------------------------------------------------
    def train(self, mode: bool = True) -> FilterFeaturesExtractor:
        """Set the training mode of everything but the filter, which stays in eval mode."""
        # One pass over the tree: SB3 calls this on every extractor copy at every update
        self.training = mode
        for child in self.children():
            child.train(mode and child is not self.filter)
        return self

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # SB3's load (and TD3's target copies) bring the filter weights this way
        if any(k.startswith(prefix + "filter.") for k in state_dict):
            self._filter_weights_loaded = True
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, features_dim)`` features of ``(B, D)`` observations (one filter call)."""
        return self._filter_features(observations, self._evader_mixtures(observations))

    def forward_joint(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, A, features_dim)`` features of joint observations ``(B, A, D)`` (every agent
        of one env copy and step): :meth:`forward` of each row, with the filter run once per
        joint observation, since its input (the detection fields) is the same for every
        agent of a copy (A times fewer filter calls)."""
        b, a, d = observations.shape
        flat = observations.reshape(b * a, d)
        mixture = tuple(t.repeat_interleave(a, dim=0) for t in self._evader_mixtures(observations[:, 0]))
        return self._filter_features(flat, mixture).view(b, a, -1)

    def critic_input_dim(self, n_agents: int) -> int:
        """Width of :meth:`critic_input` for ``n_agents`` agents."""
        one = self.filter.layout  # one evader's fields (the layout itself with one evader)
        e = self.n_evaders
        width = super().critic_input_dim(n_agents) + e * len(GAUSSIAN_FEATURES) * self.filter.n_gaussians
        if self.append_last_detection:
            width += e * sum(one.fields[n].size for n in LAST_DETECTION_FIELDS)
        if self._offset_scale is not None:
            width += n_agents * e * 4  # offsets to each top Gaussian and each last detection
        return width

    def _critic_parts(self, observations: torch.Tensor, own: torch.Tensor) -> list[torch.Tensor]:
        """The mixture once (means in map coordinates); with ``offset_unit`` (nonlinear
        offsets) also each agent's offsets to the top Gaussian and to the last detection in
        those units, which a linear first layer cannot make. Several evaders: each evader's
        mixture in evader order, then each one's record, then the offsets ``(A, E, 2)``."""
        first = observations[:, 0]
        weights, means, sigmas = self._evader_mixtures(first)  # (B, E, K), (B, E, K, 2) x 2
        evaders = range(self.n_evaders)
        parts = [p for e in evaders for p in (weights[:, e], means[:, e].flatten(1), sigmas[:, e].flatten(1))]
        record = torch.stack([first[:, self._evader_field("last_detection", e)] for e in evaders], 1)
        if self.append_last_detection:
            for e in evaders:
                parts += [record[:, e], first[:, self._evader_field("time_since_detection", e)]]
        if self._offset_scale is not None:
            top = self._squashed_offsets(means[:, None, :, 0] - own[:, :, None])  # (B, A, E, 2)
            missing = ~record_exists(record)[:, None, :, None]
            last = self._squashed_offsets(record_position(record)[:, None] - own[:, :, None])
            parts += [top.flatten(1), torch.where(missing, torch.zeros_like(last), last).flatten(1)]
        return parts

    def _evader_field(self, name: str, evader: int) -> slice:
        """Detection field ``name`` of evader ``evader`` (``layout[name]`` with one evader)."""
        return self.layout.evader_field(name, evader)

    def _squashed_offsets(self, offsets: torch.Tensor) -> torch.Tensor:
        """Offsets ``(..., 2)`` in map units as the features carry them with ``offset_unit``:
        ``tanh`` of each component in those units, or (``offset_squash="radial"``) of the
        length, the direction kept."""
        x = offsets * self._offset_scale
        if self.offset_squash != "radial":
            return torch.tanh(x)
        length = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
        # tanh(r) / r -> 1 as r -> 0: the offset itself near the searcher
        ratio = torch.where(
            length > 1e-6, torch.tanh(length) / length.clamp(min=1e-6), torch.ones_like(length)
        )
        return x * ratio

    def _evader_mixtures(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every evader's sorted mixture (:meth:`_sorted_mixture` of its one-evader view) of
        observations ``(N, D)`` of the env's layout, in one filter call: weights
        ``(N, E, K)``, means and sigmas ``(N, E, K, 2)`` (``E = 1`` with one evader)."""
        n = observations.shape[0]
        if self.n_evaders == 1:
            return tuple(t.unsqueeze(1) for t in self._sorted_mixture(observations))
        # (N, E, D1) -> (E N, D1), evader-major: one batch for the filter
        views = observations[:, self._evader_index].transpose(0, 1).reshape(n * self.n_evaders, -1)
        return tuple(
            t.view(self.n_evaders, n, *t.shape[1:]).transpose(0, 1) for t in self._sorted_mixture(views)
        )

    def _sorted_mixture(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The filter's weights ``(N, K)``, means and sigmas ``(N, K, 2)`` (map units),
        sorted by weight, largest first, of ``(N, D1)`` observations of the filter's layout
        (one evader's)."""
        if not self._filter_weights_loaded:
            raise RuntimeError(
                f"the filter has no trained weights ({self._no_weights_reason}) and no state dict "
                "has been loaded into this extractor; give an existing filter_checkpoint, or load "
                "a saved model (its zip carries the weights)"
            )
        with torch.no_grad():
            mixture = self.filter(observations)
            weights, order = torch.sort(mixture.log_weights.exp(), dim=1, descending=True, stable=True)
            pick = order[:, :, None].expand(-1, -1, 2)
            return weights, torch.gather(mixture.means, 1, pick), torch.gather(mixture.sigmas, 1, pick)

    def _filter_features(
        self, observations: torch.Tensor, mixture: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
    ) -> torch.Tensor:
        """The features of ``(B, D)`` observations from every evader's sorted mixture
        (:meth:`_evader_mixtures`: ``(B, E, K)``, ``(B, E, K, 2)`` x 2)."""
        lay = self.layout
        weights, means, sigmas = mixture
        own = observations[:, self._own]
        means = means - own[:, None, None, :]
        if self._offset_scale is not None:
            means = self._squashed_offsets(means)
            sigmas = torch.tanh(sigmas * self._offset_scale)
        gaussians = torch.cat([weights[..., None], means, sigmas], dim=-1)  # (B, E, K, 5)
        parts = [observations[:, lay.base_slice], gaussians.flatten(1)]
        if self.append_last_detection:
            for e in range(self.n_evaders):
                record = observations[:, self._evader_field("last_detection", e)]
                if self._offset_scale is not None:
                    missing = ~record_exists(record, keepdims=True)
                    rel = self._squashed_offsets(record_position(record) - own)
                    record = record.clone()
                    record[:, RECORD_POSITION] = torch.where(missing, torch.zeros_like(rel), rel)
                parts += [record, observations[:, self._evader_field("time_since_detection", e)]]
        if self.prior_action is not None:
            tops = mixture[1][:, :, 0]  # (B, E, 2) each evader's top Gaussian's mean
            target = tops[:, 0] if self.n_evaders == 1 else self._assigned_target(observations, tops)
            parts.append(self._prior_action(observations, target))
        return torch.cat(parts, dim=1)

    @property
    def prior_action_dim(self) -> int:
        """Width of the prior action at the end of the features (0 without ``prior_action``)."""
        return 0 if self.prior_action is None else self.layout.fields["own_position"].size

    def prior_actions(self, features: torch.Tensor) -> torch.Tensor:
        """The prior actions ``(..., d)`` at the end of features ``(..., features_dim)``."""
        if self.prior_action is None:
            raise ValueError("this extractor appends no prior action (prior_action=None)")
        return features[..., -self.prior_action_dim :]

    def evader_assignment(self, observations: torch.Tensor, tops: torch.Tensor) -> torch.Tensor:
        """Which evader each searcher follows, as each row of ``(B, D)`` observations sees
        it: :func:`sb3_pmc.common.assignment.assign` (the cheapest balanced split) of every
        searcher's distance in cells to every evader's top-Gaussian mean ``tops`` ``(B, E, 2)``
        (map units). A row holds every searcher's position (its own and the others' offsets,
        ``possible_agents`` order without itself), so each row computes the same split.

        :return: ``(B, N)`` evader index per searcher, identity order.
        """
        lay = self.layout
        n = lay.n_searchers
        own = observations[:, self._own].double()  # (B, 2)
        positions = own[:, None].expand(-1, n, -1)
        if n > 1:
            others = observations[:, lay["other_searchers"]].double().view(-1, n - 1, 2) + own[:, None]
            me = observations[:, lay["identity"]].argmax(dim=1)  # (B,) the row's searcher
            j = torch.arange(n, device=observations.device)[None]  # (1, N)
            # searcher j is the others' entry j - 1 past the row's searcher, j before it
            at = (j - (j > me[:, None]).long()).clamp(max=n - 2)
            gathered = torch.gather(others, 1, at[..., None].expand(-1, -1, 2))
            positions = torch.where((j == me[:, None])[..., None], positions, gathered)
        cells = torch.linalg.vector_norm(positions[:, :, None] - tops.double()[:, None], dim=-1)
        return assign(cells * lay.map_size)  # (B, N, E) costs

    def _assigned_target(self, observations: torch.Tensor, tops: torch.Tensor) -> torch.Tensor:
        """``(B, 2)``: the top-Gaussian mean of the evader each row's searcher follows
        (:meth:`evader_assignment`)."""
        split = self.evader_assignment(observations, tops)
        me = observations[:, self.layout["identity"]].argmax(dim=1, keepdim=True)
        mine = split.gather(1, me)[:, 0]  # (B,) the row's own evader
        return tops[torch.arange(len(tops), device=tops.device), mine]

    def _prior_action(self, observations: torch.Tensor, top_mean: torch.Tensor) -> torch.Tensor:
        """PMC(Heu)+Highest-Prob's action (``sb3_pmc.teams.steering.steer`` toward the top
        Gaussian's mean) for each row: ``(B, 2)``, norm at most 1."""
        lay = self.layout
        speed = observations[:, lay["identity"]] @ self._agent_speeds  # the row's agent's top speed
        step = (top_mean - observations[:, self._own]) * lay.map_size / speed[:, None]
        return step / torch.linalg.vector_norm(step, dim=1, keepdim=True).clamp(min=1.0)

    # -- introspection -------------------------------------------------------------------
    @property
    def feature_names(self) -> list[str]:
        """A name for each output feature, in order (``own_position[0]``, ``g0.lambda``...)."""
        names = super().feature_names
        k = self.filter.n_gaussians
        if self.n_evaders == 1:
            names += [f"g{i}.{p}" for i in range(k) for p in GAUSSIAN_FEATURES]
        else:  # several evaders: e1.g0.lambda, ..., as the layout names their fields
            names += [
                f"e{e}.g{i}.{p}" for e in range(self.n_evaders) for i in range(k) for p in GAUSSIAN_FEATURES
            ]
        if self.append_last_detection:
            for e in range(self.n_evaders):
                tail = "" if self.n_evaders == 1 else f"_{e}"
                names += [f"last_detection{tail}.{p}" for p in DETECTION_RECORD] + [
                    f"time_since_detection{tail}"
                ]
        if self.prior_action is not None:
            names += [f"prior_action[{i}]" for i in range(self.prior_action_dim)]
        return names


#: the extractor of each observation variant (the YAML's ``features_extractor.variant``)
EXTRACTORS: dict[str, type[ObservationFeaturesExtractor]] = {
    "base": BaseObsFeaturesExtractor,
    "detections": DetectionsFeaturesExtractor,
    "filter": FilterFeaturesExtractor,
}
