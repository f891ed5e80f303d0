# MADDPG hyperparameters for Fugitive Escape, in rl-baselines3-zoo's YAML format.
# Read by python -m sb3_pmc.train with yaml.safe_load only (never eval()); every key is
# checked by sb3_pmc.zoo.config (an unknown key, a typo or a wrong type stops the run at
# start-up with the key named and the closest allowed one suggested).
#
# Blocks: one per paper row, named <env id>-<variant>:
#   FugitiveEscape-v0-BaseObs       base observation only (no detections)
#   FugitiveEscape-v0-Detections    + the last two detections and the time since
#   FugitiveEscape-v0-FC-Random     + an FC filter trained on the random team's data
#   FugitiveEscape-v0-FC-Heu        + an FC filter trained on the heuristic team's data
#   FugitiveEscape-v0-PMC-Random    + a PMC filter trained on the random team's data
#   FugitiveEscape-v0-PMC-Heu       + a PMC filter trained on the heuristic team's data
# and the departures (docs/design.md, results/learning_ablation.md):
#   FugitiveEscape-v0-PMC-Heu-Lead  PMC-Heu + the last detection and 50-cell offsets
#   FugitiveEscape-v0-PMC-Heu-Lead-SpeedNoise  Lead + noise scaled to each agent's speed
#   FugitiveEscape-v0-PMC-Heu-Lead-RewardNorm  Lead + each agent's reward z-normalised
#   FugitiveEscape-v0-PMC-Heu-Residual  Lead + residual actors on the Highest-Prob rule
#   FugitiveEscape-v0-PMC-Heu-Cloned  Lead + plain actors cloned from that rule (TD3+BC)
#   FugitiveEscape-v0-PMC-Heu-Bounded  Lead + residual actors bounded to 0.2 around that rule
#   FugitiveEscape-v0-PMC-Heu-Bounded-Maps  ... trained on map 0 and maps 10-19
#   FugitiveEscape-v0-PMC-Heu-Bounded-2Evaders  ... against 2 evaders at once
#   FugitiveEscape-v0-PMC-Heu-Bounded-3Evaders  ... against 3 evaders at once
#   FugitiveEscape-v0               the default: the same as PMC-Heu
# Pick one with --variant (python -m sb3_pmc.train --variant BaseObs) or by its full name
# (--env FugitiveEscape-v0-BaseObs). The block name is also the run's name in the logs
# (logs/maddpg/FugitiveEscape-v0-BaseObs_1/...). Top-level keys starting with "_" only
# hold YAML anchors (shared settings) and are not blocks. --algo matd3 applies twin
# critics (policy_kwargs.n_critics 2), policy_delay 2 and target_policy_noise 0.2 on top.
#
# UNITS: every step count here is in ENV STEPS (one step of one env copy, all 6 agents
# together): n_timesteps, learning_starts, actor_learning_starts, buffer_size, train_freq.
# The loader converts them for SB3, which counts one row per agent:
#   total_timesteps = n_timesteps x n_agents, learning_starts x n_agents,
#   buffer_size x n_agents (rows), train_freq -> VecEnv steps = max(1, round(train_freq / n_envs)).
# (<env>/sb3_kwargs.yml in each run folder shows the converted values.)
# No update happens before learning_starts env steps (uniform random actions until then,
# unless warmup says otherwise),
# no actor update before actor_learning_starts: a run with -n at or below them says so in
# a warning line, and --optimize refuses such a trial length unless --allow-no-updates.
#
# Keys of a block (sb3_pmc.zoo.config.HYPERPARAMS; any other key is refused):
#   n_timesteps, policy (MlpPolicy), n_envs (env copies), env_kwargs (the env's arguments),
#   learning_rate (a number or lin_<number>: linear to 0 over training), buffer_size,
#   learning_starts, actor_learning_starts (env steps before the first actor update: the
#   critics learn alone until then; default 0), batch_size, train_freq (env steps, or
#   [k, episode]), gradient_steps, gamma, tau, policy_delay, target_policy_noise,
#   target_noise_clip, max_grad_norm (or null), residual_alpha (residual actors: TD3+BC's
#   weight of Q against the residual's size, or null), bc_alpha (plain actors: TD3+BC's
#   weight of Q against the distance to the buffer's actions, or null), bc_steps
#   (behaviour-cloning actor steps on the buffer, once, when updates start: with a scripted
#   warmup the actors start as a network copy of that team; default 0), n_steps (the
#   critics' targets from n-step returns, SB3's TD3 n_steps in the joint buffer: a copy's
#   rewards over up to n steps, stopped at an episode's end; default 1),
#   warmup (how to act before learning_starts: null, the default, SB3's uniform random
#   actions; policy: the policy, i.e. a residual actor's Highest-Prob rule plus its untrained
#   residual; or a scripted team: heuristic, eed, random, highest-prob:CHECKPOINT,
#   filter-search:CHECKPOINT, or highest-prob / filter-search with the block's own filter; the exploration noise is added to each, as SB3 adds it to its
#   random actions; a team is rebuilt from env_kwargs and the seed on --resume),
#   action_rule (null, the default: the critics learn on the clip of policy + noise, as SB3
#   stores it; unit_disc: on the action the env executes, a vector longer than 1 scaled to
#   norm 1, in the buffer, the TD3 target actions and the actor update alike),
#   noise_type (normal, ornstein-uhlenbeck, ou-discrete or null), noise_std (the noise's
#   amplitude: normal's std, ou-discrete's output scale; a number or lin_<number>: decays
#   linearly to 0), noise_decay_fraction (lin_ noise reaches 0 after this share of training;
#   default 1), noise_theta and noise_sigma (ou-discrete only; defaults 0.15 and 15),
#   noise_per_agent (equal, the default, or speed: agent i's noise x min_speed / max_speed_i,
#   the same in cells per step: 1 for the parties, 20/127 for the helicopter; normal or
#   ou-discrete), normalize_rewards (true: each agent's sampled reward z-normalised over the
#   stored transitions; default false), online_filter (null: the filter stays frozen; a
#   mapping: it is fitted during training on the true evader positions, options
#   learning_rate, batch_size, gradient_steps, weight_decay, max_grad_norm, rehearsal (a
#   dataset folder whose rows make rehearsal_fraction of every batch; null), accept_every
#   (0: every step's weights are read at once; N: every N steps the fitted copy replaces the
#   read one only if it scores better on held-out own states and, with rehearsal, no worse
#   than the start on held-out warm-start episodes) and accept_rows (4096); {} for their
#   defaults), privileged_critic (true: the critics, never the actors, also read the
#   evader's true position and velocity from the env's infos, kept in the buffer: training
#   only, predict and evaluation stay observation-only; default false), policy_kwargs (below).
# policy_kwargs (a YAML mapping, never a string): net_arch, activation_fn, n_critics,
#   share_parameters, share_features_extractor, optimizer_class, optimizer_kwargs (the
#   optimiser's arguments, checked against its constructor: eps: 1e-5 is the number; not
#   lr, which is learning_rate), critic_input (concat, the paper's, or compact: each shared
#   field once), critic_trunk (null, or shared: heads on one observation trunk),
#   residual_scale and residual_squash (residual actors only: action = squash(prior +
#   residual_scale x output); squash clip, the default, per component; disc: scaled into
#   the unit disc as the env executes it; disc_st: the same with a straight-through
#   gradient; residual_scale below 1 bounds the residual, default 1), residual_per_agent
#   (equal, the default: the same bound in action units; speed: agent i's bound x
#   min_speed / max_speed_i, the same in cells per step), critic_layer_norm
#   (true: layer norm after each hidden layer of the critics; default false),
#   features_extractor: {variant: base | detections | filter, class (an allowed extractor
#   class, default the variant's), filter_checkpoint: PATH, and for filter only:
#   append_last_detection: true|false, offset_unit: CELLS or null, offset_squash:
#   component (default: tanh of each component) | radial (tanh of the length, the
#   direction kept; with offset_unit), prior_action:
#   top_gaussian or null (residual actors), filter_init: checkpoint (default) | random
#   (the checkpoint's architecture with random weights)}.
# ou-discrete is the authors' OU noise: x += theta (0 - x) + sigma N(0, 1) per env step, x = 0
# at each episode start, action noise = noise_std x; theirs was noise_std: lin_0.1,
# noise_decay_fraction: 0.75 (stationary std 2.85 at first: actions mostly +-1 for ~7 steps).
# SB3's ornstein-uhlenbeck is another process (dt 0.01, no output scale).
# Classes are dotted paths from an allow-list (torch.nn.ReLU, torch.nn.Tanh, torch.optim.Adam,
# sb3_pmc.common.extractors.FilterFeaturesExtractor, stable_baselines3.common.noise.*ActionNoise,
# sb3_pmc.maddpg.noise.DiscreteOUActionNoise).
# A bare 1e-3 (a string to PyYAML) is read as the number wherever a number is expected
# (sb3_pmc.zoo.schema), optimizer_kwargs included; !!float 1e-3 works too.
# Override from the command line: -params batch_size:256 policy_kwargs.net_arch:[32,32]
#
# Filter checkpoints (paths relative to the working directory) are what
# python -m sb3_pmc.fit_filter writes as data/filters/{arch}_{policy}.pt, from a dataset
# of python -m sb3_pmc.collect, e.g.
#   python -m sb3_pmc.collect --policy heuristic --episodes 300 --seed 0 --out data/heuristic_train
#   python -m sb3_pmc.fit_filter --model pmc --data data/heuristic_train --out data/filters/pmc_heuristic.pt
# A missing data/filters/pmc_heuristic.pt is replaced by the repository's shipped
# pretrained/pmc_heuristic.pt (a log line says so; the run's config.yml records the file
# used), so the PMC-Heu blocks and the default train in a fresh clone; the other filters
# (fc_random, fc_heuristic, pmc_random) must be made first (the error gives the commands).
# The saved model carries the filter's weights, so it loads without the .pt file.
#
# CPU budget: these settings aim at <= 1 hour per run on 2 cores (--num-threads 2 on an idle
# machine, 1 when something else shares it: small ops stall on oversubscribed threads).
# The env is cheap (~5000 env steps/s with 8 copies, ~2500 with the policy acting); the
# updates are the cost (one joint update of 6 agents, batch 256, 64-unit nets: see
# python -m sb3_pmc.bench train), so updates come in bursts: 2 gradient steps every 64 env
# steps (1 per 32 env steps; the authors did about 1 per episode, ~1 per 200 env steps).
# The authors used 256-unit nets, batch 256, OU noise decaying to 0, gamma 0.97, tau 0.01,
# lr 5e-4, gradient clip 0.5.

_common: &common
  n_timesteps: !!float 1.5e6
  policy: MlpPolicy
  n_envs: 8
  learning_rate: !!float 5e-4
  buffer_size: 200000
  learning_starts: 10000
  batch_size: 256
  train_freq: 64
  gradient_steps: 2
  gamma: 0.97
  tau: 0.01
  policy_delay: 1
  target_policy_noise: 0.0
  max_grad_norm: 0.5
  noise_type: normal
  noise_std: 0.1
  env_kwargs: {}

_nets: &nets
  net_arch: {pi: [64, 64], qf: [64, 64, 64]}
  activation_fn: torch.nn.ReLU

FugitiveEscape-v0-BaseObs:
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor: {variant: base}

FugitiveEscape-v0-Detections:
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor: {variant: detections}

FugitiveEscape-v0-FC-Random:
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor: {variant: filter, filter_checkpoint: data/filters/fc_random.pt}

FugitiveEscape-v0-FC-Heu:
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor: {variant: filter, filter_checkpoint: data/filters/fc_heuristic.pt}

FugitiveEscape-v0-PMC-Random:
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor: {variant: filter, filter_checkpoint: data/filters/pmc_random.pt}

FugitiveEscape-v0-PMC-Heu: &pmc_heu
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor: {variant: filter, filter_checkpoint: data/filters/pmc_heuristic.pt}

# PMC(Heu) with observations that let the actor lead (departures from the paper, see
# docs/design.md "Observations that let the actor lead"): the last detection (position,
# velocity) and the time since appended, the Gaussians' offsets in units of 50 cells
# (tanh-squashed) instead of map units. Chosen on validation episodes by
# python -m sb3_pmc.learning_ablation (results/learning_ablation.md).
FugitiveEscape-v0-PMC-Heu-Lead:
  <<: *common
  policy_kwargs:
    <<: *nets
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0

# Lead + exploration noise of the same size in cells per step for every agent
# (noise_per_agent: speed: the helicopter's x 20/127), so the helicopter's noise (12.7 cells
# per step otherwise) is narrower than its detection range and a lock-on can be learned.
FugitiveEscape-v0-PMC-Heu-Lead-SpeedNoise:
  <<: *common
  noise_per_agent: speed
  policy_kwargs:
    <<: *nets
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0

# Lead + each agent's reward z-scored with the replay buffer's mean and std at sampling (the
# authors' normalisation; the per-agent shaped rewards differ in scale by 10x). The best
# configuration without a scripted prior in results/learning_ablation.md (0.58 +- 0.04 vs
# Lead's 0.49 +- 0.05 on the validation episodes at 300 k env steps, 3 seeds).
FugitiveEscape-v0-PMC-Heu-Lead-RewardNorm:
  <<: *common
  normalize_rewards: true
  policy_kwargs:
    <<: *nets
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0

# Lead + residual actors: each actor's output is added to the action of the scripted
# PMC(Heu)+Highest-Prob rule (toward the filter's top Gaussian, landing on it when within
# reach), which the extractor appends to the features (prior_action; the agents' speeds
# come from the env). The output layers start near 0: the untrained team is that rule.
# The critics learn alone for the first third of training (a random critic's gradients
# pull the actors off the rule: validation detection 0.88 -> 0.01 in 50 k env steps), and
# the residual is anchored to 0 in TD3+BC's form (alpha 2.5, their default).
FugitiveEscape-v0-PMC-Heu-Residual:
  <<: *common
  actor_learning_starts: 500000
  residual_alpha: 2.5
  policy_kwargs:
    <<: *nets
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0
      prior_action: top_gaussian

# Lead + plain actors cloned from the PMC(Heu)+Highest-Prob rule: the warm-up is the rule's
# team (+ noise) driven by the block's own filter (warmup: highest-prob), and when updates
# start the actors learn its actions by behaviour cloning (bc_steps supervised steps on the
# buffer); the critics then learn alone for the first third of training, and TD3+BC's
# anchor (bc_alpha 2.5, their default) keeps the actors near the buffer's actions. At act
# time the actors are networks alone: nothing scripted is added (unlike -Residual). The
# warm-up is a sixth of training (50 k env steps at Table 3's budget 0.2), for a faithful
# copy. Chosen on validation episodes by python -m sb3_pmc.learning_ablation
# (lead_bc_anchor_long; without the anchor the cloned team collapses once the actors learn).
FugitiveEscape-v0-PMC-Heu-Cloned:
  <<: *common
  normalize_rewards: true
  warmup: highest-prob
  learning_starts: 250000
  bc_steps: 10000
  actor_learning_starts: 500000
  bc_alpha: 2.5
  policy_kwargs:
    <<: *nets
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0

# Lead + residual actors as -Residual, the residual bounded: action = prior + 0.2 x output,
# scaled into the unit disc as the env executes it, with a straight-through gradient
# (residual_scale, residual_squash), so no update can take a searcher's action further than 0.28 (0.2 x sqrt 2) from
# the rule; the anchor and the burn-in as -Residual. learning_starts is 5x the common one, so
# Table 3's budget 0.2 trains exactly the ablation's lead_residual_bounded_anchor (10 k). Chosen
# on validation episodes by python -m sb3_pmc.learning_ablation.
FugitiveEscape-v0-PMC-Heu-Bounded:
  <<: *common
  learning_starts: 50000
  actor_learning_starts: 500000
  residual_alpha: 2.5
  policy_kwargs:
    <<: *nets
    residual_scale: 0.2
    residual_squash: disc_st
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0
      prior_action: top_gaussian

# ... trained on a distribution of maps: each training episode on map 0 (Table 3's) or one of
# maps 10-19. The generalisation grid's unseen maps are 1-5, so none of them is trained on;
# the bounded residual trained on map 0 alone falls 0.001 below its rule there
# (results/generalisation_bounded.md).
FugitiveEscape-v0-PMC-Heu-Bounded-Maps:
  <<: *common
  learning_starts: 50000
  actor_learning_starts: 500000
  residual_alpha: 2.5
  env_kwargs:
    map_seeds: [0, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
  policy_kwargs:
    <<: *nets
    residual_scale: 0.2
    residual_squash: disc_st
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0
      prior_action: top_gaussian

# ... against 2 evaders at once (beyond the paper): the one-evader filter runs per evader, the
# extractor appends every evader's mixture, and the prior action is the split rule's (each
# searcher to the top Gaussian of the evader the balanced assignment gives it:
# sb3_pmc/teams/split.py). Table 3 of this env: python -m sb3_pmc.reproduce --env-kwargs n_evaders:2
FugitiveEscape-v0-PMC-Heu-Bounded-2Evaders:
  <<: *common
  learning_starts: 50000
  actor_learning_starts: 500000
  residual_alpha: 2.5
  env_kwargs:
    n_evaders: 2
  policy_kwargs:
    <<: *nets
    residual_scale: 0.2
    residual_squash: disc_st
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0
      prior_action: top_gaussian

# ... against 3 evaders at once (beyond the paper): the one-evader filter runs per evader, the
# extractor appends every evader's mixture, and the prior action is the split rule's (each
# searcher to the top Gaussian of the evader the balanced assignment gives it:
# sb3_pmc/teams/split.py). Table 3 of this env: python -m sb3_pmc.reproduce --env-kwargs n_evaders:3
FugitiveEscape-v0-PMC-Heu-Bounded-3Evaders:
  <<: *common
  learning_starts: 50000
  actor_learning_starts: 500000
  residual_alpha: 2.5
  env_kwargs:
    n_evaders: 3
  policy_kwargs:
    <<: *nets
    residual_scale: 0.2
    residual_squash: disc_st
    features_extractor:
      variant: filter
      filter_checkpoint: data/filters/pmc_heuristic.pt
      append_last_detection: true
      offset_unit: 50.0
      prior_action: top_gaussian

# The default block (no --variant): the paper's method, PMC(Heu).
FugitiveEscape-v0: *pmc_heu
