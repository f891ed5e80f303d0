"""PettingZoo ParallelEnvs (Fugitive Escape by default) as one Stable-Baselines3 ``VecEnv``,
built through SuperSuit.

:func:`make_parallel_vec_env` stacks ``n_copies`` independent copies of a PettingZoo
ParallelEnv (a registered id or any factory).
Each copy is ``supersuit.pettingzoo_env_to_vec_env_v1(parallel_env)`` (a ``MarkovVectorEnv``,
one row per agent), and the copies are concatenated the way ``supersuit.concat_vec_envs_v1``
does it (``MakeCPUAsyncConstructor(num_cpus)``), in this process or in ``num_cpus``
subprocesses.

Row order
---------
Row ``i`` of every array (observations, rewards, dones, infos, ``reset_infos``) is agent
``possible_agents[i % n_agents]`` of copy ``i // n_agents``::

    row:   0 .. n_agents-1 | n_agents .. 2 n_agents-1 | ...
    copy:  0               | 1                        | ...

so ``obs.reshape(n_copies, n_agents, -1)[c, k]`` is agent ``k`` of copy ``c``. Every copy
steps, ends and auto-resets as one (all agents end together).

Fixes over SuperSuit 3.11 + SB3 2.9
-----------------------------------
1. ``seed(s)`` works with SB3 semantics: it stores the seeds for the next ``reset()`` and
   returns them, one per row (copy ``c`` is seeded ``s + c``). ``set_options`` and
   ``reset(seed=..., options=...)`` are forwarded instead of dropped.
2. ``info["TimeLimit.truncated"] = truncated and not terminated`` on every row and step, so
   replay buffers (``handle_timeout_termination``) bootstrap through time limits.
   ``info["terminal_observation"]`` is kept.
3. Each copy is built by its own constructor (no cloned RNG state) and reset with seed
   exactly ``seed + copy_index``, in process and in subprocesses alike (SuperSuit would
   give subprocess ``p`` ``seed + p`` and add ``+ j`` inside it, so copies collide). With
   ``seed=None`` one random base seed is drawn, so copies still differ.
4. On auto-reset the final step's infos are not overwritten by the next episode's reset
   infos; those go to ``reset_infos[i]`` (SB3's place for them), which the initial
   ``reset()`` fills as well (also in subprocess mode, where SuperSuit returns them
   undecoded).
5. ``close()`` lets each subprocess close its copies and exit (SuperSuit's sends an
   instruction the children reject), and runs by itself on garbage collection or at exit:
   SuperSuit's children are not daemons, so a program that forgot ``close()`` would hang.
6. ``step()`` checks the action batch in this process before any copy steps: shape
   ``(num_envs, *action_space.shape)``, real numbers, no NaN / inf; a bad batch raises a
   ``ValueError`` and the VecEnv stays usable. (SuperSuit's stack fails deep in numpy with
   "Output array is the wrong shape", steps complex actions as their real part, and a
   subprocess that meets an error exits, so the next call gets ``ConnectionResetError``.)
   After any error inside a subprocess the VecEnv says so instead: ``RuntimeError``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import secrets
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import supersuit
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn
from supersuit.vector import ConcatVecEnv, MakeCPUAsyncConstructor, ProcConcatVec
from supersuit.vector.multiproc_vec import decompress_info
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

import fugitive_escape
from fugitive_escape import ObservationLayout
from sb3_pmc.common.env_match import plain_env_kwargs

__all__ = ["FugitiveVecEnv", "make_parallel_vec_env"]

# Private reset-option key carrying per-copy (seed, options); stripped before the env sees it.
_CONTROL_KEY = "_sb3_pmc_copy_control"
# Info key under which a copy nests its reset infos, so MarkovVectorEnv cannot merge them.
_RESET_INFO_KEY = "_sb3_pmc_reset_info"


class _CopyWrapper(BaseParallelWrapper):
    """One copy of the ParallelEnv: knows its index, picks its seed and options out of the
    private reset option, and nests its reset infos under ``_RESET_INFO_KEY``.

    :param env: the ParallelEnv of this copy.
    :param copy_index: the copy's index in the VecEnv.
    """

    def __init__(self, env: ParallelEnv, copy_index: int) -> None:
        super().__init__(env)
        self.copy_index = copy_index

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict]]:
        options = dict(options or {})
        control = options.pop(_CONTROL_KEY, None)
        if control is not None:
            # Ignore whatever seed SuperSuit computed (seed + p + j); ours is exact.
            seed, own_options = control[self.copy_index]
            options.update(own_options)
        obs, infos = self.env.reset(seed=seed, options=options or None)
        return obs, {agent: {_RESET_INFO_KEY: info} for agent, info in infos.items()}


EnvSource = str | Callable[..., ParallelEnv]


def _build(env_id: EnvSource, env_kwargs: dict[str, Any]) -> ParallelEnv:
    """A registered id through :func:`fugitive_escape.make`, a factory by calling it."""
    return fugitive_escape.make(env_id, **env_kwargs) if isinstance(env_id, str) else env_id(**env_kwargs)


def _make_copy(env_id: EnvSource, env_kwargs: dict[str, Any], copy_index: int) -> Any:
    """Constructor of copy ``copy_index`` (module level, so subprocesses can unpickle it)."""
    return supersuit.pettingzoo_env_to_vec_env_v1(_CopyWrapper(_build(env_id, env_kwargs), copy_index))


class FugitiveVecEnv(SB3VecEnvWrapper):
    """SB3 VecEnv over SuperSuit's concatenated copies (build it with :func:`make_parallel_vec_env`).

    :param venv: SuperSuit's ``ConcatVecEnv`` or ``ProcConcatVec`` of ``_CopyWrapper`` copies.
    :param n_agents: agents per copy.
    :param n_copies: number of copies.
    :param possible_agents: the agents of one copy, in row order.
    :param layout: the env's ``ObservationLayout`` (``None`` for envs without one).
    :param identity_field: ``(start, stop)`` of the observation's agent-identity one-hot, as
        the env's ``identity_field`` says (``None`` for envs without one).
    :param render_mode: the env's render mode.
    :param seed: base seed of the first ``reset()``; ``None`` draws one at random.
    :param env_kwargs: every field of the env's config as JSON values (what a model built
        on this VecEnv records, :mod:`sb3_pmc.common.env_match`); ``None`` for envs without
        a config dataclass.
    """

    def __init__(
        self,
        venv: ConcatVecEnv | ProcConcatVec,
        n_agents: int,
        n_copies: int,
        possible_agents: Sequence[str],
        layout: ObservationLayout | None,
        render_mode: str | None,
        seed: int | None = None,
        identity_field: tuple[int, int] | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if venv.num_envs != n_agents * n_copies:
            raise ValueError(f"venv has {venv.num_envs} rows, expected {n_copies} x {n_agents}")
        # Set before VecEnvWrapper.__init__, which calls get_attr("render_mode").
        self.n_agents = n_agents
        self.n_copies = n_copies
        self.possible_agents = list(possible_agents)
        self.layout = layout
        self.identity_field = identity_field
        self.env_kwargs = env_kwargs
        self._render_mode = render_mode
        self._failure: str | None = None  # an error that left the subprocesses unusable
        # Subprocesses are not daemons: without a close() before exit, multiprocessing would
        # wait for them forever; this closes them on garbage collection or at exit.
        self._finalizer = (
            weakref.finalize(self, _close_venv, venv) if isinstance(venv, ProcConcatVec) else None
        )
        # SuperSuit's __init__ skips SB3's VecEnv.__init__ (no _seeds, _options, ...): run it.
        VecEnvWrapper.__init__(self, venv)
        self.seed(seed)

    # -- seeding and reset ---------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Store the seeds of the next ``reset()``: copy ``c`` gets ``seed + c``.

        :param seed: base seed, an int >= 0; ``None`` draws one at random (copies still differ).
        :return: the seed of each row (its copy's seed).
        :raises TypeError: ``seed`` is not an int (``True``, ``1.5``...).
        :raises ValueError: ``seed`` is negative (checked here: in a subprocess the env's
            refusal would end the subprocess).
        """
        seed = secrets.randbits(31) if seed is None else _check_int("seed", seed, 0)
        self._seeds = [seed + i // self.n_agents for i in range(self.num_envs)]
        return self._seeds

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Store reset options for the next ``reset()`` (a copy uses its first row's).

        :param options: one dict for all rows, or one per row.
        """
        VecEnv.set_options(self, options)

    def reset(self, seed: int | None = None, options: dict | None = None) -> VecEnvObs:
        """Reset every copy with the stored seeds and options (then forget them).

        :param seed: if given, same as ``seed(seed)`` first.
        :param options: if given, same as ``set_options(options)`` first.
        :return: the observations; reset infos go to ``self.reset_infos``.
        """
        self._check_usable()
        if seed is not None:
            self.seed(seed)
        if options is not None:
            self.set_options(options)
        n = self.n_agents
        control = [(self._seeds[c * n], self._options[c * n]) for c in range(self.n_copies)]
        # seed=None: SuperSuit's own seed arithmetic would collide across subprocesses.
        with self._failing_kills_subprocesses():
            observations, infos = self.venv.reset(seed=None, options={_CONTROL_KEY: control})
        if isinstance(self.venv, ProcConcatVec):
            # ProcConcatVec.reset returns its children's compressed infos as they are.
            infos = decompress_info(self.num_envs, self.venv.idx_starts, infos)
        self.reset_infos = [dict(info.get(_RESET_INFO_KEY, info)) for info in infos]
        self._reset_seeds()
        self._reset_options()
        return observations

    # -- stepping ------------------------------------------------------------------------
    def step_async(self, actions: np.ndarray) -> None:
        """Check the action batch here, then hand it to the copies (see fix 6).

        :param actions: ``(num_envs, *action_space.shape)`` real numbers, finite; row ``i``
            is agent ``possible_agents[i % n_agents]`` of copy ``i // n_agents``.
        :raises ValueError: wrong shape, not real numbers (complex, strings...), NaN or inf;
            nothing is stepped and the VecEnv stays usable.
        :raises RuntimeError: an earlier error left the subprocesses unusable.
        """
        self._check_usable()
        self.venv.step_async(self._checked_actions(actions))

    def _checked_actions(self, actions: Any) -> np.ndarray:
        # Runs every step: a shape compare, a dtype letter and one isfinite pass.
        a = np.asarray(actions)
        expected = (self.num_envs, *self.action_space.shape)
        if a.shape != expected:
            raise ValueError(
                f"actions must have shape {expected} ({self.n_copies} copies x {self.n_agents} agents "
                f"= {self.num_envs} rows, each {self.action_space.shape}), got shape {a.shape}"
            )
        kind = a.dtype.kind
        if kind not in "biuf":  # bool, int, unsigned, float: real numbers
            what = "complex numbers" if kind == "c" else "not numbers"
            raise ValueError(f"actions must be real numbers, got dtype {a.dtype} ({what})")
        if kind == "f" and not np.isfinite(a).all():
            r = int(np.flatnonzero(~np.isfinite(a.reshape(len(a), -1)).all(axis=1))[0])
            agent = self.possible_agents[r % self.n_agents]
            raise ValueError(
                f"actions contain NaN or inf: row {r} (copy {r // self.n_agents}, agent {agent!r}) "
                f"is {a[r].tolist()}; nothing was stepped"
            )
        return a

    def _check_usable(self) -> None:
        if self._failure is not None:
            raise RuntimeError(
                f"this VecEnv is unusable: an earlier call failed in subprocess mode ({self._failure}) "
                "and its subprocesses have exited or are out of step; close() it and make a new one"
            )

    @contextlib.contextmanager
    def _failing_kills_subprocesses(self):
        """Remember an error raised while the subprocesses work: a child that meets one
        sends it and exits, so later calls would only get ``ConnectionResetError``."""
        try:
            yield
        except BaseException as err:
            if isinstance(self.venv, ProcConcatVec):
                self._failure = f"{type(err).__name__}: {err}"
            raise

    def step_wait(self) -> VecEnvStepReturn:
        """Step every copy; auto-reset copies that ended.

        :return: observations, rewards, dones (bool), infos with ``TimeLimit.truncated``
            (and ``terminal_observation`` on done rows).
        """
        self._check_usable()
        with self._failing_kills_subprocesses():
            observations, rewards, terminations, truncations, infos = self.venv.step_wait()
        terminations = np.asarray(terminations, dtype=bool)
        truncations = np.asarray(truncations, dtype=bool)
        dones = terminations | truncations
        # Copy: ProcConcatVec may hand out one shared dict for several rows.
        infos = [dict(info) for info in infos]
        for i, info in enumerate(infos):
            reset_info = info.pop(_RESET_INFO_KEY, None)
            if reset_info is not None:
                self.reset_infos[i] = reset_info
            info["TimeLimit.truncated"] = bool(truncations[i] and not terminations[i])
        return observations, np.asarray(rewards), dones, infos

    # -- attributes and shutdown ---------------------------------------------------------
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``render_mode`` in any mode; other attributes of each row's ParallelEnv in process.

        :param attr_name: attribute name.
        :param indices: rows to read (default all).
        :raises AttributeError: unknown attribute, or any other than ``render_mode`` in
            subprocess mode.
        """
        rows = list(self._get_indices(indices))
        if attr_name == "render_mode":
            return [self._render_mode for _ in rows]
        if not isinstance(self.venv, ConcatVecEnv):
            raise AttributeError(f"get_attr({attr_name!r}) is not available in subprocess mode")
        copies = self.venv.vec_envs
        return [getattr(copies[i // self.n_agents].par_env.unwrapped, attr_name) for i in rows]

    def close(self) -> None:
        """Close every copy and stop the subprocesses."""
        if self._finalizer is not None:
            self._finalizer()  # runs once; later calls are no-ops
        else:
            self.venv.close()


def _check_int(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int, or an error naming ``name``: a bool (``True`` is an int to
    Python) or a float is a ``TypeError``, an int below ``minimum`` a ``ValueError``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _close_venv(venv: ConcatVecEnv | ProcConcatVec) -> None:
    """Close SuperSuit's venv; in subprocess mode let each child close its copies and exit."""
    if isinstance(venv, ProcConcatVec):
        # SuperSuit's close() sends an instruction its children reject (they die without
        # closing their envs); send the ones they understand.
        for pipe, proc in zip(venv.pipes, venv.procs, strict=True):
            if proc.is_alive():
                try:
                    pipe.send("close")
                    pipe.recv()
                    pipe.send("terminate")
                except (OSError, EOFError):
                    pass
        for proc in venv.procs:
            proc.join(timeout=5)
    venv.close()  # kills any child still alive, closes the pipes


def make_parallel_vec_env(
    n_copies: int = 1,
    env_kwargs: dict | None = None,
    seed: int | None = None,
    num_cpus: int = 0,
    env_id: EnvSource = "FugitiveEscape-v0",
) -> FugitiveVecEnv:
    """Build an SB3 VecEnv of ``n_copies`` copies of the env, one row per (copy, agent).

    Row ``i`` is agent ``possible_agents[i % n_agents]`` of copy ``i // n_agents``.

    :param n_copies: number of independent env copies (an int >= 1).
    :param env_kwargs: keyword arguments of the env (``fugitive_escape.make(env_id, **env_kwargs)``).
    :param seed: base seed of the first reset, an int >= 0 (copy ``c`` gets ``seed + c``);
        ``None`` draws one at random. ``VecEnv.seed`` (e.g. from ``TD3(..., seed=0)``)
        overrides it.
    :param num_cpus: 0 or 1 runs every copy in this process; more runs the copies in
        ``min(num_cpus, n_copies)`` subprocesses.
    :param env_id: a registered env id (:func:`fugitive_escape.make`) or a factory of
        PettingZoo ParallelEnvs called with ``env_kwargs`` (as SB3's ``make_parallel_vec_env`` takes
        an id or a callable; picklable, e.g. a module-level class, for ``num_cpus > 1``).
    :return: the VecEnv.
    :raises TypeError: an argument of the wrong type (``n_copies=True``, ``seed=1.5``...).
    :raises ValueError: an int argument out of range.
    """
    n_copies = _check_int("n_copies", n_copies, 1)
    num_cpus = _check_int("num_cpus", num_cpus, 0)
    if seed is not None:
        seed = _check_int("seed", seed, 0)
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise TypeError(f"env_kwargs must be a dict or None, got {type(env_kwargs).__name__} {env_kwargs!r}")
    if not (isinstance(env_id, str) or callable(env_id)):
        raise TypeError(
            f"env_id must be a registered id (str) or a ParallelEnv factory, got {type(env_id).__name__} {env_id!r}"
        )
    env_kwargs = dict(env_kwargs or {})
    # One env here for the spaces and layout (children can't be asked); it also builds the
    # map in this process, which forked subprocesses inherit.
    probe = _build(env_id, env_kwargs)
    possible_agents = list(probe.possible_agents)
    obs_space: spaces.Space = probe.observation_space(possible_agents[0])
    act_space: spaces.Space = probe.action_space(possible_agents[0])
    layout = getattr(probe.unwrapped, "layout", None)
    identity_field = getattr(probe.unwrapped, "identity_field", None)
    config = getattr(probe.unwrapped, "config", None)
    recorded = plain_env_kwargs(config) if dataclasses.is_dataclass(config) else None
    render_mode = probe.unwrapped.render_mode
    probe.close()

    # One constructor per copy, not clones of one env (clones share its RNG state).
    env_fns = [functools.partial(_make_copy, env_id, env_kwargs, c) for c in range(n_copies)]
    venv = MakeCPUAsyncConstructor(min(num_cpus, n_copies))(env_fns, obs_space, act_space)
    try:
        return FugitiveVecEnv(
            venv,
            n_agents=len(possible_agents),
            n_copies=n_copies,
            possible_agents=possible_agents,
            layout=layout,
            render_mode=render_mode,
            seed=seed,
            identity_field=None
            if identity_field is None
            else (int(identity_field[0]), int(identity_field[1])),
            env_kwargs=recorded,
        )
    except BaseException:
        _close_venv(venv)  # don't leave subprocesses behind
        raise


def __getattr__(name: str):
    # the name before the rename (it shadowed SB3's make_vec_env, which builds other VecEnvs)
    if name == "make_vec_env":
        import warnings

        warnings.warn(
            "sb3_pmc.common.vec_env.make_vec_env is now make_parallel_vec_env",
            DeprecationWarning,
            stacklevel=2,
        )
        return make_parallel_vec_env
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
