"""What every filter shares: the common interface, the registry of architectures, the
decoding of the detection fields by name, and self-describing checkpoints.

Two kinds of input, both read from the env's :class:`ObservationLayout` by field name:

- ``"detections"`` filters (PMC, FC) take one searcher's observation ``(B, D)`` or just its
  detection fields ``(B, F)`` — exactly what the env gives the team;
- ``"sequence"`` filters (LSTM, GNN, VRNN, VRNN-GNN) take windows of the whole team's
  observations ``(B, W, A, D)`` (the last ``W = 16`` steps, oldest first).

A checkpoint (:meth:`BaseFilter.save`) holds the architecture name and arguments, the
observation layout, the weights and the training dataset's metadata, so
:func:`load_filter` rebuilds the model without knowing how it was made, and refuses a file
that is corrupt, of another format, or recorded with another observation layout.

**Format versions.** :data:`CHECKPOINT_FORMAT` is ``"sb3-pmc-filter-2"``: format 2 is when
``"pmc"`` became the authors' layout (:mod:`sb3_pmc.filters.pmc`). A format-1 checkpoint
still loads, as what it was (:func:`upgrade_spec`): its ``"pmc"`` is this package's first PMC,
now ``"pmc_v1"``, and its ``"fc"`` the sigmoid-means FC; every other architecture is
unchanged. The same rule rebuilds a filter spec recorded in an SB3 zip
(:func:`sb3_pmc.features.extractors.filter_spec_of`): a spec without ``"format"`` was written before
format 2, so the shipped MADDPG zips keep their filter. A checkpoint of any other format is
refused with a message naming its format and the refit command.

Checkpoints written by :func:`sb3_pmc.filters.fit.fit_filter` say whether their fit
finished: ``training["fit_complete"]`` is ``False`` in the copies kept while it runs and
``True`` (with ``training["stop_reason"]``) in the one written when it ends, so a fit that
was killed leaves a file :func:`load_filter` refuses (:class:`UnfinishedFitError`) unless
``allow_unfinished=True``. A checkpoint without the field (written before it existed, or by
:meth:`BaseFilter.save` outside a fit) is of the legacy format and loads as before.
"""

from __future__ import annotations

import io
import math
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn

from fugitive_escape.observation import (
    RECORD_POSITION,
    ObservationLayout,
    record_exists,
    record_position,
    record_time,
    record_velocity,
)
from sb3_pmc.common.model_card import ShippedFileMismatch, verify_shipped
from sb3_pmc.common.provenance import atomic_write_bytes
from sb3_pmc.filters.mixture import N_GAUSSIANS, Mixture, mixture_nll
from sb3_pmc.version import __version__

CHECKPOINT_FORMAT = "sb3-pmc-filter-2"
#: what each earlier format's architecture names are now: ``{format: {arch: (arch, hparams)}}``
#: (the hparams are added to the recorded ones: defaults that changed since)
LEGACY_FORMATS: dict[str, dict[str, tuple[str, dict[str, Any]]]] = {
    # format 2: "pmc" is the authors' layout; FC got a choice of means (the default may change)
    "sb3-pmc-filter-1": {"pmc": ("pmc_v1", {}), "fc": ("fc", {"means": "sigmoid"})},
}
#: the format of a filter spec that records none (written before format 2)
SPEC_FORMAT_WITHOUT_VERSION = "sb3-pmc-filter-1"
REFIT_COMMAND = "python -m sb3_pmc.fit_filter --model pmc --data DIR --out PATH --overwrite"
FILTERS: dict[str, type[BaseFilter]] = {}


class FilterCheckpointError(ValueError):
    """A filter checkpoint that is corrupt, of another format, or for another layout."""


class UnfinishedFitError(FilterCheckpointError):
    """A checkpoint kept while a fit ran, by a fit that never finished (killed, crashed)."""


class ShippedFilterMismatch(FilterCheckpointError, ShippedFileMismatch):
    """A shipped filter checkpoint whose sha256 is not the one its folder's model card records
    (both a :class:`FilterCheckpointError` and a
    :class:`~sb3_pmc.common.model_card.ShippedFileMismatch`)."""


def upgrade_spec(arch: Any, hparams: dict[str, Any] | None, fmt: str | None) -> tuple[Any, dict[str, Any]]:
    """The architecture name and hparams of today for ones recorded in format ``fmt``.

    :param arch: the recorded architecture name.
    :param hparams: the recorded constructor arguments.
    :param fmt: the recorded format (``None``: a filter spec written before format 2).
    :return: ``(arch, hparams)`` to build now; unchanged for the current format.
    :raises FilterCheckpointError: a format this version cannot read.
    """
    fmt = SPEC_FORMAT_WITHOUT_VERSION if fmt is None else fmt
    hparams = dict(hparams or {})
    if fmt == CHECKPOINT_FORMAT:
        return arch, hparams
    if fmt not in LEGACY_FORMATS:
        known = ", ".join(map(repr, [CHECKPOINT_FORMAT, *LEGACY_FORMATS]))
        raise FilterCheckpointError(
            f"filter checkpoint format {fmt!r} is not one this version reads ({known}); refit it: {REFIT_COMMAND}"
        )
    new_arch, added = LEGACY_FORMATS[fmt].get(arch, (arch, {}))
    return new_arch, {**added, **hparams}


def register_filter(cls: type[BaseFilter]) -> type[BaseFilter]:
    """Class decorator: make ``cls`` loadable by its ``arch`` name."""
    FILTERS[cls.arch] = cls
    return cls


class DetectionFields:
    """Named views into the detection fields, as torch tensors (cells and steps normalised).

    :param layout: the observation layout.
    """

    def __init__(self, layout: ObservationLayout) -> None:
        self.layout = layout
        self.size = layout.size - layout.base_size
        self._start, self._last, self._prev, self._dt = (
            layout.detection_field(name)
            for name in ("evader_start", "last_detection", "previous_detection", "time_since_detection")
        )
        # x_hat = x_last + dt * v_last, in map units: dt is in T units, v in v_scale units
        self.motion_scale = layout.max_timesteps * layout.velocity_scale / layout.map_size

        def width(s: slice) -> int:
            return s.stop - s.start

        #: the last-axis width of each entry of :meth:`decode`
        self.widths: dict[str, int] = {
            "t": width(self._dt),  # the record's time plus dt, or dt alone
            "start": width(self._start),
            "last": width(self._last),
            "previous": width(self._prev),
            "dt": width(self._dt),
            "dt_log": width(self._dt),
            "motion": width(RECORD_POSITION),
            "origin": width(RECORD_POSITION),
            "velocity": width(RECORD_POSITION),
        }

    def width(self, *names: str) -> int:
        """The width of the entries ``names`` of :meth:`decode` concatenated (a branch's input)."""
        return sum(self.widths[n] for n in names)

    def of(self, x: torch.Tensor) -> torch.Tensor:
        """The detection fields of ``x``: a full observation ``(..., D)`` or the fields."""
        if x.shape[-1] == self.layout.size:
            return x[..., self.layout.detection_slice]
        if x.shape[-1] == self.size:
            return x
        raise ValueError(
            f"expected observations with {self.layout.size} or detection fields with {self.size} "
            f"values in the last axis, got shape {tuple(x.shape)}"
        )

    def decode(self, fields: torch.Tensor) -> dict[str, torch.Tensor]:
        """``t, start (.., 2), last (.., 5), previous (.., 5), dt``, the motion estimate, its
        ``origin`` (the last detection's position, or the start before any) and ``velocity``
        (the last detection's, or 0 before any), and ``dt_log`` (``log(1 + dt T) / log(1 + T)``,
        ``T`` the episode's steps)."""
        start = fields[..., self._start]
        last = fields[..., self._last]
        prev = fields[..., self._prev]
        dt = fields[..., self._dt]
        has_last = record_exists(last, keepdims=True)
        t = torch.where(has_last, record_time(last, keepdims=True) + dt, dt)
        origin = torch.where(has_last, record_position(last), start)
        velocity = torch.where(has_last, record_velocity(last), torch.zeros_like(start))
        motion = (origin + dt * self.motion_scale * velocity).clamp(0.0, 1.0)
        # dt on a log scale, 0 at a detection and 1 at a whole episode: 21 steps is 0.37 of
        # it where dt itself is 0.005, so a small net can tell short gaps from long ones
        steps = self.layout.max_timesteps
        dt_log = torch.log1p(dt.clamp(min=0.0) * steps) / math.log1p(steps)
        return {
            "t": t, "start": start, "last": last, "previous": prev, "dt": dt, "motion": motion,
            "origin": origin, "velocity": velocity, "dt_log": dt_log,
        }  # fmt: skip


def flush_denormals(t: torch.Tensor) -> torch.Tensor:
    """``t`` with denormal floats set to zero.

    Weight decay leaves unused weights around 1e-39; on a CPU, arithmetic on such
    denormals is 10-50x slower (a fitted LSTM: 23 ms per batch instead of 1 ms), and they
    carry no information. Checkpoints are written and read with them flushed.
    """
    if not t.is_floating_point():
        return t
    tiny = torch.finfo(t.dtype).tiny
    return torch.where(t.abs() < tiny, torch.zeros_like(t), t)


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int = 2) -> nn.Sequential:
    """``layers`` hidden ReLU layers of ``hidden`` units, then a linear ``out_dim`` output."""
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


class BaseFilter(nn.Module):
    """A learned filter: observations in, a :class:`Mixture` over the evader position out.

    :param layout: the env's observation layout (stored in the checkpoint).
    :param n_gaussians: mixture components N_g.
    """

    arch: ClassVar[str] = "base"
    input_kind: ClassVar[str] = "detections"  # or "sequence"
    window: ClassVar[int] = 1
    #: the allowed values of the hparams that are choices (checked by the config reader)
    hparam_choices: ClassVar[dict[str, tuple]] = {}

    def __init__(self, layout: ObservationLayout, n_gaussians: int = N_GAUSSIANS) -> None:
        super().__init__()
        self.layout = layout
        self.n_gaussians = n_gaussians
        self.fields = DetectionFields(layout)
        self.hparams: dict[str, Any] = {"n_gaussians": n_gaussians}

    def forward(self, x: torch.Tensor) -> Mixture:  # pragma: no cover - abstract
        raise NotImplementedError

    def training_loss(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss to minimise, NLL)`` of targets ``y (B, 2)``; VRNNs add their KL term."""
        nll = mixture_nll(self(x), y)
        return nll, nll

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> Mixture:
        """The mixture in eval mode without gradients (restores the previous mode)."""
        was_training = self.training
        self.eval()
        try:
            return self(x)
        finally:
            self.train(was_training)

    # -- checkpoints ---------------------------------------------------------------------
    def checkpoint(self, dataset: dict | None = None, training: dict | None = None) -> dict:
        """The self-describing checkpoint dict (plain types and tensors only)."""
        return {
            "format": CHECKPOINT_FORMAT,
            "arch": self.arch,
            "hparams": dict(self.hparams),
            "layout": self.layout.to_dict(),
            "state_dict": {
                k: flush_denormals(v.detach().cpu().clone()) for k, v in self.state_dict().items()
            },
            "dataset": dataset or {},
            "training": training or {},
            "package_version": __version__,
        }

    def save(self, path, dataset: dict | None = None, training: dict | None = None) -> None:
        """Write the checkpoint atomically.

        :param path: destination file (``.pt``).
        :param dataset: metadata of the training dataset (policy, seeds, hash...).
        :param training: how it was trained (hyperparameters, epochs, best validation NLL).
        """
        buf = io.BytesIO()
        torch.save(self.checkpoint(dataset, training), buf)
        atomic_write_bytes(path, buf.getvalue())


def filter_from_checkpoint(data: dict, expected_layout: ObservationLayout | None = None) -> BaseFilter:
    """Rebuild a filter from a checkpoint dict (see :func:`load_filter`)."""
    fmt = data.get("format") if isinstance(data, dict) else None
    if not isinstance(fmt, str) or not fmt.startswith("sb3-pmc-filter-"):
        got = fmt if isinstance(data, dict) else type(data).__name__
        raise FilterCheckpointError(f"not a filter checkpoint of format {CHECKPOINT_FORMAT!r} (got {got!r})")
    arch, hparams = upgrade_spec(data.get("arch"), data.get("hparams"), fmt)
    if arch not in FILTERS:
        raise FilterCheckpointError(f"unknown filter architecture {arch!r}; known: {sorted(FILTERS)}")
    try:
        layout = ObservationLayout.from_dict(data["layout"])
    except (KeyError, ValueError) as err:
        raise FilterCheckpointError(f"checkpoint observation layout is unusable: {err}") from None
    if expected_layout is not None and layout != expected_layout:
        mine, theirs = layout.to_dict(), expected_layout.to_dict()
        differ = ", ".join(
            f"{k}: checkpoint {mine.get(k)!r}, env {theirs.get(k)!r}"
            for k in sorted(set(mine) | set(theirs))
            if mine.get(k) != theirs.get(k)
        )
        raise FilterCheckpointError(
            f"the checkpoint was trained on observation layout {layout!r}, which does not match the "
            f"env's {expected_layout!r} ({differ}); retrain the filter for this env"
        )
    model = FILTERS[arch](layout, **hparams)
    try:
        model.load_state_dict({k: flush_denormals(v) for k, v in data["state_dict"].items()})
    except RuntimeError as err:
        raise FilterCheckpointError(
            f"checkpoint weights (format {fmt!r}) do not fit a {arch} filter: {err}; refit it: {REFIT_COMMAND}"
        ) from None
    model.dataset_metadata = data.get("dataset", {})
    model.training_metadata = data.get("training", {})
    return model


def unfinished_fit(training: dict) -> str | None:
    """Why a checkpoint's ``training`` metadata marks an unfinished fit, or ``None``.

    ``None`` for a finished fit (``fit_complete`` true) and for the legacy format (no
    ``fit_complete``): a legacy file cannot be judged, since its history stops at the best
    epoch, so a killed fit and one that stopped early look alike.
    """
    if not isinstance(training, dict) or training.get("fit_complete", True) is not False:
        return None
    best, epochs = training.get("best_epoch", "?"), training.get("epochs", "?")
    return (
        f"the fit that wrote it did not finish (killed or crashed after epoch {best} of {epochs}, "
        "the best validated until then, whose weights these are)"
    )


def load_filter(
    path, expected_layout: ObservationLayout | None = None, *, allow_unfinished: bool = False
) -> BaseFilter:
    """Load any filter checkpoint written by :meth:`BaseFilter.save`.

    A checkpoint left by a fit that did not finish (see the module docstring) is refused by
    default; with ``allow_unfinished=True`` it loads with a warning. Legacy checkpoints,
    without the ``fit_complete`` marker, load without one.

    A file listed in its folder's ``model_card.json`` (``pretrained/pmc_heuristic.pt``) must
    have the sha256 recorded there (:mod:`sb3_pmc.common.model_card`).

    :param path: the checkpoint file (or a binary file object, not checked against a card).
    :param expected_layout: refuse a checkpoint trained on another observation layout.
    :param allow_unfinished: load the checkpoint of an unfinished fit (with a
        ``UserWarning``) instead of refusing it.
    :raises FilterCheckpointError: corrupt or truncated file, other format, other layout, bad
        weights.
    :raises ShippedFilterMismatch: its sha256 is not the one its folder's model card records.
    :raises UnfinishedFitError: the checkpoint of an unfinished fit, unless
        ``allow_unfinished``.
    """
    # every architecture is registered here: importing this module imported the package
    # sb3_pmc.filters first, which imports each architecture's module (pmc, recurrent, graph)
    if isinstance(path, (str, os.PathLike)):
        try:
            content = Path(path).read_bytes()
        except FileNotFoundError:
            raise
        except OSError as err:  # a folder, no permission...
            raise FilterCheckpointError(
                f"{path}: cannot read it as a filter checkpoint ({err.strerror})"
            ) from None
        # a file listed in its folder's model_card.json must be the one shipped (the bytes
        # checked are the bytes loaded)
        verify_shipped(path, content, error=ShippedFilterMismatch)
    else:  # a binary file object
        content = path.read()
    if not zipfile.is_zipfile(io.BytesIO(content)):
        # torch.save writes a zip archive; torch's own error for anything else is unhelpful
        # ("[Errno 22] Invalid argument" for a truncated one)
        what = "it is empty" if not content else f"{len(content)} bytes that are not a complete torch archive"
        raise FilterCheckpointError(
            f"{path} is not a filter checkpoint ({what}): truncated or damaged, or another kind of "
            f"file; copy it again or refit it: {REFIT_COMMAND}"
        )
    try:
        data = torch.load(io.BytesIO(content), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a damaged or foreign file
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise FilterCheckpointError(
            f"{path} is not a readable filter checkpoint (damaged, or not written by BaseFilter.save: "
            f"{reason}); copy it again or refit it: {REFIT_COMMAND}"
        ) from None
    model = filter_from_checkpoint(data, expected_layout)
    why = unfinished_fit(model.training_metadata)
    if why is not None:
        if not allow_unfinished:
            raise UnfinishedFitError(
                f"{path}: {why}. Fit again (python -m sb3_pmc.fit_filter ... --overwrite), or "
                "pass allow_unfinished=True to load_filter to use it anyway"
            )
        warnings.warn(f"{path}: {why}; loaded anyway (allow_unfinished=True)", UserWarning, stacklevel=2)
    return model
