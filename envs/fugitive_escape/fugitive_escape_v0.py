"""
# Fugitive Escape

| Import             | `from fugitive_escape import fugitive_escape_v0`         |
|--------------------|-----------------------------------------------------------|
| Actions            | Continuous                                                |
| Parallel API       | Yes                                                       |
| Manual Control     | No                                                        |
| Agents             | `agents= ['party_0', ..., 'party_4', 'helicopter_0']` |
| Agents             | 6 (5 search parties + 1 helicopter by default)            |
| Action Shape       | (2,)                                                      |
| Action Values      | [-1, 1]                                                   |
| Observation Shape  | (35,) with the defaults (see the layout below)            |
| Observation Values | [-1, 1]                                                   |
| Registered id      | `FugitiveEscape-v0` (`fugitive_escape.make`)              |

A heterogeneous search team must find and track a scripted, evasive fugitive on a
2428 x 2428 cell map (21 m a cell, about 51 km a side; one step is one minute) where
detections are rare. The evader starts in the north-east corner and runs, preferring dense
forest, for one of two hideouts the team does not know; it evades searchers that track it
and gives up for the known hideout when tracked for too long. The domain is the one of
"Adversarial Search and Tracking with Multiagent Reinforcement Learning in Sparsely
Observable Environment" (Wu, Ye et al.), rebuilt from `shared/spec/fugitive_escape.md`.

### Agents
Learning agents are the search parties (max speed 20 cells/step, detection factor k 0.75)
and the helicopters (127 cells/step, k 0.5; fly 200 steps, then grounded for 40 without
moving or detecting). Static cameras (k 1.0) are part of the world, not agents: an L-shaped
net at x = 2028 and y = 2028, one at each known hideout, one at the evader's start and 33
hidden ones at random positions.

### Detection
`r100 = detection_factor * c(detector cell) * k * speed(target) + 1`; certain within r100,
probability falling linearly to 0 at 3 r100. With the default factor 4 and the evader at
15 cells/step, a search party in open ground (c = 0.8) is certain within 37 cells.

### Action space
Per searcher a `Box(-1, 1, (2,), float32)` velocity command: each component is clipped to
[-1, 1], a vector longer than 1 is scaled to norm 1, and the velocity is the action times
the searcher's max speed. Positions are rounded to cells, clipped to the map, and blocked
by mountains (a blocked step slides along one axis or stays). Actions with NaN or inf,
complex or not numbers, of the wrong shape, for an unknown agent, or missing raise
`ValueError` naming the agent and leave the env unchanged. `step()` after the episode
ended raises `fugitive_escape.env.EpisodeOverError` (both a `RuntimeError` and a
`ValueError`): call `reset()`. The AEC `env()` instead warns and ignores such a call, as
PettingZoo's `OrderEnforcingWrapper` does.

### Observation space
Per searcher a flat `Box(float32)`, identical for all agents, with the versioned layout of
`fugitive_escape.observation.ObservationLayout` (always read fields by name:
`env.layout["own_position"]`; `env.identity_field` is the identity one-hot's
`(start, stop)`, for agent-generic learners):

| field | size | meaning |
|---|---|---|
| time | 1 | t / max_timesteps |
| own_position | 2 | own (x, y) / map_size |
| identity | n_searchers | one-hot of the searcher (also tells its type) |
| known_hideouts | 2 x n_known | each known hideout relative to itself / map_size |
| other_searchers | 2 x (n - 1) | every other searcher relative to itself / map_size |
| detected_now | 1 | this searcher detects the evader now |
| evader_start | 2 | the evader's start (x0, y0) / map_size |
| last_detection | 5 | (t, x, y, vx, vy) of the team's latest detection, normalised |
| previous_detection | 5 | the one before (t = -1 while it does not exist) |
| time_since_detection | 1 | (t - t_last) / max_timesteps |

The first six fields are the base observation, the last four the detection fields. The
observation never contains the true evader position.

With `n_evaders > 1` the layout is version `fugitive-escape-obs-2`: `detected_now` has one
number per evader and the four detection fields come once per evader, in evader order, as
`evader_start_<e>`, `last_detection_<e>`, `previous_detection_<e>`,
`time_since_detection_<e>` (read them with `env.layout.evader_field("last_detection", e)`;
size `35 + 14 (n_evaders - 1)` with the default team). With one evader the layout is
version 1's, as above.

### Several evaders
`n_evaders` (default 1: the paper's game, bit for bit) evaders play at once. Each has its
own start (drawn in the north-east spawn square, at least `evader_start_spacing` = 100
cells from the others', or fixed with `evader_starts`), with a camera at each start; its
own unknown hideouts (drawn per evader; the known ones are the episode's); its own goal,
modes and tracked histories, reacting to the searchers as the single evader does. An evader
within 50 cells of one of its hideouts leaves the game (it stops, is no longer detected);
the episode terminates when all have left.

### Rewards
Per searcher per step: +3 when this searcher detects the evader (cameras earn nothing),
minus 0.5 x (distance from this searcher to the evader) / 2428. With several evaders, +3
for each evader it detects, minus 0.5 x (distance to the nearest evader in the game) / 2428.

### Termination and truncation
Terminated when the evader is within 50 cells of any hideout of the episode (with several
evaders: when every evader has reached one of its hideouts); truncated at `max_timesteps`
(4320). All agents end together.

### Infos
Per agent, for logging and datasets only (a policy must not read them): `t`,
`evader_position` and `evader_velocity` (cells, cells/step), `detected_by` (bool per
searcher, `possible_agents` order), `camera_detected`, `evader_mode`
(`cruise`/`evade`/`hide`/`give_up`); on the last step also `episode_metrics`
(`detection_rate`, `closest_distance`, `reward`, `length`, `reached_hideout`).
With several evaders `evader_position`, `evader_velocity` are `(n_evaders, 2)`,
`detected_by` `(n_evaders, n_searchers)`, `camera_detected` `(n_evaders,)`, `evader_mode`
a tuple, and `evader_in_game` `(n_evaders,)` says who is still in the game;
`episode_metrics` has each evader's `detection_rate` and `closest_distance` (over the steps
it was in the game) averaged over the evaders, `reached_hideout` (all did),
`any_detection_rate` (share of steps a searcher detects any evader),
`evaders_reached_hideout`, and `per_evader` (a dict per evader: `detection_rate`,
`closest_distance`, `length`, `reached_hideout`).

### Arguments
``` python
fugitive_escape_v0.parallel_env(render_mode=None, **config)
```
`config` is any field of `fugitive_escape.config.FugitiveConfig`, with the spec's value as
default: `map_seed=0`, `map_seeds=()` (a pool of map seeds: each `reset` draws the episode's
map from it, for training on a distribution of maps), `detection_factor=4.0` (3.0 low, 7.0
high), `max_timesteps=4320`,
`n_search_parties=5`, `search_party_speed=20`, `n_helicopters=1`, `helicopter_speed=127`,
`helicopter_flight_steps=200`, `helicopter_recharge_steps=40`, `evader_max_speed=15`,
`n_known_hideouts=1`, `n_unknown_hideouts=2`, `n_random_cameras=33`, `n_evaders=1`,
`evader_starts=()`, `evader_start_spacing=100.0`, ... Invalid values
(`map_seed=-1`, `n_search_parties=2.5`, `camera_net_x=3000`, `n_evaders=0`, ...) raise
`ValueError` naming the argument; numpy scalars (`np.int64(3)`, `np.float32(4.0)`) are accepted as numbers.

`render_mode="rgb_array"` draws terrain, mountain, hideouts (known / unknown), cameras,
searchers with their detection ranges, the evader and recent trails (several evaders each
in its colour, `fugitive_escape.render.EVADER_COLOURS`, hollow once out of the game);
`fugitive_escape.render.save_gif` writes an episode as an animated GIF.
`render_mode="human"` draws the same frame in a matplotlib window at every `reset` and
`step` (at most `metadata["render_fps"]` frames a second; `render()` redraws it and returns
`None`, `close()` closes it); with `MPLBACKEND=Agg` (matplotlib's choice without a display)
the window is drawn off screen, so PettingZoo's `render_test` runs headless.
`metadata["render_modes"]` is `["human", "rgb_array"]`.

### Version History
* v0: initial release (observation layout `fugitive-escape-obs-1`).
* v0, later (errors only; dynamics, spaces and observations unchanged): complex actions and
  string arrays are refused instead of cast; `step()` after the episode ended raises
  `EpisodeOverError` for any actions (`{}` used to fail inside numpy); a negative
  `map_seed` raises a `ValueError` naming it.
* v0, later (API only): `identity_field` property, the identity one-hot's `(start, stop)`.
* v0, later (a new argument; the default episodes unchanged): `map_seeds`, a pool of maps
  drawn per episode.
* v0, later (rendering and argument checks; dynamics, spaces and observations unchanged):
  `render_mode="human"` (a matplotlib window of the `rgb_array` frame); numpy scalars are
  accepted for number arguments (`n_search_parties=np.int64(3)`); a camera-net coordinate
  (`camera_net_x`, `camera_net_y`, `camera_net_start`, `camera_net_end`) outside the map
  raises a `ValueError` naming it and the map size (it used to be clipped onto the edge).
* v0, later (new arguments; the default episodes, spaces, observations and layout unchanged
  bit for bit): `n_evaders`, `evader_starts`, `evader_start_spacing`; several evaders use
  observation layout `fugitive-escape-obs-2`.
"""

from pettingzoo.utils.conversions import parallel_to_aec

from fugitive_escape.env import FugitiveEscapeEnv

__all__ = ["ENV_ID", "env", "parallel_env", "raw_env"]

ENV_ID = "FugitiveEscape-v0"


def parallel_env(**kwargs) -> FugitiveEscapeEnv:
    """The native ParallelEnv (see the module docstring for arguments)."""
    return FugitiveEscapeEnv(**kwargs)


raw_env = parallel_env


def env(**kwargs):
    """The AEC version, converted with ``parallel_to_aec``."""
    return parallel_to_aec(parallel_env(**kwargs))
