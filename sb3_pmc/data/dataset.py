"""The on-disk format of filter datasets, and its checks.

A dataset is a folder::

    DIR/
      data.npz        compressed numpy arrays, one row per (episode, step)
      metadata.json   what made it, and the sha256 of data.npz

``data.npz`` holds, for ``N`` rows (every step of every episode, t = 0 included, in
episode then time order):

====================== ================= ===============================================
array                  shape, dtype      meaning
====================== ================= ===============================================
``detection_fields``   (N, F) float32    the filter inputs: the team's detection fields
                                          (``layout.detection_slice`` of any searcher)
``observations``       (N, A, D) float32 every searcher's full observation
``evader_position``    (N, 2) float32    the true evader position / map_size, in [0, 1]
``evader_velocity``    (N, 2) float32    the true evader velocity, cells / step
``detected``           (N,) bool         a search party or helicopter detects it now
``episode``            (N,) int64        the episode id (its env seed)
``t``                  (N,) int32        the step within the episode
``evader``             (N,) int64        several evaders only: whose rows (see below)
====================== ================= ===============================================

``metadata.json`` holds ``format`` (:data:`FORMAT_VERSION`), ``env_kwargs``, ``layout``
(:meth:`ObservationLayout.to_dict`), ``possible_agents``, ``policy``, ``seeds``,
``n_episodes``, ``n_rows``, ``package_version``, ``data_sha256`` and the provenance of the
run. Writes are atomic and the metadata is written last, so a collection killed while it
writes leaves nothing that loads; loading verifies the hash, the layout, that every array is
there with the same number of rows, and that this number is the metadata's ``n_rows``.

**Several evaders** (``env_kwargs`` with ``n_evaders > 1``): the rows are one-evader rows,
one per evader and step it plays, evader by evader within an episode (all of evader 0's
steps, then evader 1's; :mod:`sb3_pmc.data.rollout`), so the dataset is a one-evader
dataset: the observations are each evader's view (``ObservationLayout.single_evader_view``)
and ``layout`` is the one-evader layout (version 1) with the env's team and scales, which a
one-evader filter reads and ``fit_filter`` fits unchanged; the true position, velocity and
``detected`` are that evader's. The ``evader`` array (:data:`EVADER_ARRAY`) says whose row
each is, and ``metadata.json`` has ``n_evaders`` (:data:`EVADERS_FIELD`); each (episode,
evader) is its own sequence (:func:`sequence_starts`), while validation splits keep whole
episodes (every evader of an episode on the same side). A one-evader dataset has neither,
and is byte for byte what it was before evaders could be several.

A collection stopped by Ctrl-C writes the episodes it finished as a *partial* dataset: its
``seeds`` are the finished ones and ``partial`` (:data:`PARTIAL_FIELD`) holds the planned
``seeds``, the ``max_steps`` and the ``resume`` command that completes it
(``python -m sb3_pmc.collect ... --resume``). :func:`load_dataset` refuses it unless asked
(``allow_partial``), naming that command.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import fugitive_escape
from fugitive_escape.observation import ObservationLayout
from sb3_pmc.common.provenance import atomic_write_bytes, provenance, write_json
from sb3_pmc.version import __version__

FORMAT_VERSION = "sb3-pmc-dataset-1"
DATA_FILE = "data.npz"
METADATA_FILE = "metadata.json"
#: the fields every metadata.json has
METADATA_FIELDS = (
    "format", "env_kwargs", "layout", "possible_agents", "policy", "seeds", "n_episodes", "n_rows",
    "package_version", "data_sha256", "provenance",
)  # fmt: skip
ARRAYS = (
    "detection_fields",
    "observations",
    "evader_position",
    "evader_velocity",
    "detected",
    "episode",
    "t",
)

#: the array of several-evader datasets saying whose row each is (absent with one evader)
EVADER_ARRAY = "evader"
#: the metadata field of a several-evader dataset: the env's evader count
EVADERS_FIELD = "n_evaders"

#: the metadata field of a partial dataset (absent from a complete one)
PARTIAL_FIELD = "partial"


class DatasetError(ValueError):
    """A dataset that is missing, corrupt, or does not match what the caller needs."""


@dataclass
class Dataset:
    """A loaded dataset: the arrays of :data:`ARRAYS` and the metadata."""

    arrays: dict[str, np.ndarray]
    metadata: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def __len__(self) -> int:
        return int(self.arrays["t"].shape[0])

    @property
    def layout(self) -> ObservationLayout:
        """The observation layout the dataset was recorded with."""
        return ObservationLayout.from_dict(self.metadata["layout"])

    @property
    def episodes(self) -> np.ndarray:
        """The distinct episode ids, in order."""
        return np.unique(self.arrays["episode"])

    @property
    def n_evaders(self) -> int:
        """The evaders of the game the rows were collected in (1: a one-evader dataset)."""
        return int(self.metadata.get(EVADERS_FIELD, 1))

    @property
    def evader(self) -> np.ndarray:
        """``(N,)`` whose row each is (all 0 in a one-evader dataset)."""
        if EVADER_ARRAY in self.arrays:
            return self.arrays[EVADER_ARRAY]
        return np.zeros(len(self), dtype=np.int64)


def _dataset_layout(env) -> ObservationLayout:
    """The layout a dataset of ``env`` is stored in: the one-evader layout (per-evader rows)."""
    return env.layout.single_evader_layout()


def _check_evader_rows(env, arrays: dict[str, np.ndarray]) -> str | None:
    """Why ``arrays`` cannot be a dataset of ``env`` as to its evaders (None: they can)."""
    n_evaders = env.layout.n_evaders
    if n_evaders == 1:
        if EVADER_ARRAY in arrays:
            return (
                f"an {EVADER_ARRAY!r} array belongs to a dataset of several evaders, "
                "but its env has n_evaders=1"
            )
        return None
    if EVADER_ARRAY not in arrays:
        return (
            f"a dataset of n_evaders={n_evaders} holds one-evader rows per evader and needs the "
            f"{EVADER_ARRAY!r} array (collect it with python -m sb3_pmc.collect)"
        )
    evader = np.asarray(arrays[EVADER_ARRAY])
    if evader.ndim != 1 or evader.dtype.kind not in "iu":
        return f"the {EVADER_ARRAY!r} array must be 1-d integers, got {evader.dtype} of shape {evader.shape}"
    if len(evader) and not (evader.min() >= 0 and evader.max() < n_evaders):
        return (
            f"the {EVADER_ARRAY!r} array must hold evader indices 0..{n_evaders - 1}, "
            f"got {evader.min()}..{evader.max()}"
        )
    return None


def sequence_starts(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """``(N,)`` bool: where a sequence of consecutive steps starts, i.e. a new episode or,
    in a dataset of several evaders, a new (episode, evader).

    :param arrays: a dataset's arrays (``Dataset.arrays``, or rows as collected).
    """
    episode = np.asarray(arrays["episode"])
    starts = np.r_[True, episode[1:] != episode[:-1]] if len(episode) else np.zeros(0, dtype=bool)
    if EVADER_ARRAY in arrays and len(episode):
        evader = np.asarray(arrays[EVADER_ARRAY])
        starts[1:] |= evader[1:] != evader[:-1]
    return starts


def save_dataset(
    out: str | Path,
    arrays: dict[str, np.ndarray],
    env_kwargs: dict[str, Any],
    policy: str,
    seeds: list[int],
    overwrite: bool = False,
    command: str | None = None,
    extra_metadata: dict[str, Any] | None = None,
) -> Path:
    """Write a dataset folder atomically (data first, metadata with its hash last).

    :param out: the dataset folder.
    :param arrays: every array of :data:`ARRAYS`, same number of rows (and, for an env of
        several evaders, :data:`EVADER_ARRAY`).
    :param env_kwargs: the env arguments used.
    :param policy: name of the search team that produced it.
    :param seeds: the episode seeds.
    :param overwrite: replace an existing dataset folder.
    :param command: provenance command (default: this process's command line).
    :param extra_metadata: more JSON fields for ``metadata.json`` (e.g. a derived dataset's
        ``target_steps_ahead``); they may not replace the standard ones.
    :raises FileExistsError: ``out`` exists and is not empty, unless ``overwrite``.
    :raises ValueError: missing arrays, arrays of different lengths, or an ``evader`` array
        that does not fit the env's evader count.
    """
    out = Path(out)
    missing = [a for a in ARRAYS if a not in arrays]
    if missing:
        raise ValueError(f"dataset arrays missing: {missing}")
    names = [*ARRAYS, *([EVADER_ARRAY] if EVADER_ARRAY in arrays else [])]
    n = {name: len(arrays[name]) for name in names}
    if len(set(n.values())) != 1:
        raise ValueError(f"dataset arrays disagree on the number of rows: {n}")
    clash = sorted(set(extra_metadata or {}) & {*METADATA_FIELDS, EVADERS_FIELD})
    if clash:
        raise ValueError(f"extra_metadata may not replace the standard fields {clash}")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty; pass --overwrite to replace it")
    env = fugitive_escape.parallel_env(**env_kwargs)
    why = _check_evader_rows(env, arrays)
    if why:
        raise ValueError(why)
    buf = io.BytesIO()
    np.savez_compressed(buf, **{name: arrays[name] for name in names})
    data = buf.getvalue()
    metadata = {
        "format": FORMAT_VERSION,
        "env_kwargs": env_kwargs,
        "layout": _dataset_layout(env).to_dict(),
        "possible_agents": list(env.possible_agents),
        "policy": policy,
        "seeds": [int(s) for s in seeds],
        "n_episodes": len(seeds),
        "n_rows": int(n["t"]),
        "package_version": __version__,
        "data_sha256": hashlib.sha256(data).hexdigest(),
        "provenance": provenance(command),
    }
    if env.layout.n_evaders > 1:  # a one-evader dataset's metadata stays as it was
        metadata[EVADERS_FIELD] = env.layout.n_evaders
    metadata.update(extra_metadata or {})
    made = [p for p in (out, *out.parents) if not p.exists()]
    out.mkdir(parents=True, exist_ok=True)
    try:
        (out / METADATA_FILE).unlink(missing_ok=True)  # invalidate first, so a crash loads nothing
        atomic_write_bytes(out / DATA_FILE, data)
        write_json(out / METADATA_FILE, metadata)
    except BaseException:
        if made:  # the folders made here go again: a full disk leaves no empty dataset folder
            (out / DATA_FILE).unlink(missing_ok=True)
            for p in made:
                try:
                    p.rmdir()
                except OSError:
                    break
        raise
    return out


def load_dataset(
    path: str | Path, expected_layout: ObservationLayout | None = None, allow_partial: bool = False
) -> Dataset:
    """Load and check a dataset folder.

    :param path: the dataset folder.
    :param expected_layout: refuse the dataset unless it was recorded with this layout
        (default: the layout the current env gives for the dataset's own env arguments; for
        several evaders its one-evader layout, that of the per-evader rows).
    :param allow_partial: load a partial dataset (an interrupted collection's finished
        episodes) too, e.g. to complete it.
    :raises DatasetError: missing or corrupt files, another format, a layout mismatch,
        metadata that is not a JSON object, arrays that disagree with each other or with
        the metadata's ``n_rows``, evader rows that do not fit the env's evader count, or
        a partial dataset (unless ``allow_partial``).
    """
    path = Path(path)
    meta_path, data_path = path / METADATA_FILE, path / DATA_FILE
    if not meta_path.is_file():
        raise DatasetError(f"{path} is not a dataset (no {METADATA_FILE}: missing or interrupted)")
    try:
        metadata = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{meta_path} is corrupt: {err}") from None
    if not isinstance(metadata, dict):
        raise DatasetError(
            f"{meta_path} is corrupt: expected a JSON object of dataset metadata, "
            f"got a JSON {_json_type(metadata)}"
        )
    if metadata.get("format") != FORMAT_VERSION:
        raise DatasetError(f"{path}: dataset format {metadata.get('format')!r}, expected {FORMAT_VERSION!r}")
    partial = metadata.get(PARTIAL_FIELD)
    if partial is not None and not allow_partial:
        planned = partial.get("seeds", []) if isinstance(partial, dict) else []
        resume = partial.get("resume") if isinstance(partial, dict) else None
        raise DatasetError(
            f"{path} is a partial dataset ({len(metadata.get('seeds') or [])} of {len(planned)} "
            "episodes: its collection was interrupted); complete it with "
            + (resume or "python -m sb3_pmc.collect ... --resume (the same arguments)")
        )
    if not data_path.is_file():
        raise DatasetError(f"{path}: {DATA_FILE} is missing")
    data = data_path.read_bytes()
    if hashlib.sha256(data).hexdigest() != metadata.get("data_sha256"):
        raise DatasetError(f"{data_path} does not match the hash in {METADATA_FILE} (corrupt or replaced)")
    env = _metadata_env(path, metadata)
    if expected_layout is None:
        expected_layout = _dataset_layout(env)
    stored = metadata.get("layout")
    if stored != expected_layout.to_dict():
        stored = stored if isinstance(stored, dict) else {"version": stored}
        raise DatasetError(
            f"{path} was recorded with observation layout {stored.get('version')!r} "
            f"({stored.get('fields')}), which does not match the current env's "
            f"{expected_layout.version!r} ({expected_layout.to_dict()['fields']}); collect it again"
        )
    with np.load(io.BytesIO(data)) as npz:
        missing = [name for name in ARRAYS if name not in npz.files]
        if missing:
            raise DatasetError(f"{data_path} lacks the arrays {missing}")
        arrays = {name: npz[name] for name in ARRAYS}
        if EVADER_ARRAY in npz.files:
            arrays[EVADER_ARRAY] = npz[EVADER_ARRAY]
    why = _check_evader_rows(env, arrays)
    if why:
        raise DatasetError(f"{data_path}: {why}")
    rows = {name: len(a) if a.ndim else 0 for name, a in arrays.items()}
    if len(set(rows.values())) != 1:
        raise DatasetError(f"{data_path}: the arrays disagree on the number of rows: {rows}")
    n_rows, stated = rows["t"], metadata.get("n_rows")
    if isinstance(stated, bool) or not isinstance(stated, int) or stated != n_rows:
        raise DatasetError(
            f"{path}: {METADATA_FILE} says n_rows = {stated!r} but {DATA_FILE} holds {n_rows} rows "
            "(metadata edited or from another dataset); collect it again"
        )
    return Dataset(arrays, metadata)


def _metadata_env(path: Path, metadata: dict[str, Any]):
    """The env a dataset's metadata names, checked against its ``n_evaders``.

    :raises DatasetError: ``env_kwargs`` that are not an object or make no valid env, or an
        evader count that is not the env's.
    """
    meta_path = path / METADATA_FILE
    env_kwargs = metadata.get("env_kwargs")
    if not isinstance(env_kwargs, dict):
        raise DatasetError(
            f"{meta_path}: 'env_kwargs' must be a JSON object of env arguments, got {env_kwargs!r}"
        )
    try:
        env = fugitive_escape.parallel_env(**env_kwargs)
    except ValueError as err:
        raise DatasetError(f"{meta_path}: its env_kwargs do not make a valid env: {err}") from None
    stated_evaders = metadata.get(EVADERS_FIELD, 1)
    if stated_evaders != env.layout.n_evaders:
        raise DatasetError(
            f"{path}: {METADATA_FILE} says {EVADERS_FIELD} = {stated_evaders!r} but its env_kwargs make "
            f"{env.layout.n_evaders} evader(s) (metadata edited); collect it again"
        )
    return env


def _json_type(value: Any) -> str:
    """The JSON name of a value's type, for messages."""
    names = {list: "array", str: "string", bool: "boolean", int: "number", float: "number"}
    return "null" if value is None else names.get(type(value), type(value).__name__)


def split_episodes(arrays: dict[str, np.ndarray]) -> dict[int, dict[str, np.ndarray]]:
    """A dataset's rows, episode by episode: episode id -> that episode's rows (in order).

    :param arrays: the arrays of :data:`ARRAYS` (``Dataset.arrays``).
    """
    episode = arrays["episode"]
    return {int(e): {name: a[episode == e] for name, a in arrays.items()} for e in np.unique(episode)}
