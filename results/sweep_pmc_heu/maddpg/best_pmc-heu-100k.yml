# command: python -m sb3_pmc.train --algo maddpg --env FugitiveEscape-v0 -params policy_kwargs.features_extractor.filter_checkpoint:pretrained/pmc_heuristic.pt --optimize -n 100000 --max-total-trials 20 --n-evaluations 3 --eval-episodes 10 --sampler tpe --pruner median --n-startup-trials 5 --study-name pmc-heu-100k -f results/sweep_pmc_heu --seed 1000 --no-progress
# git: d55b3e25bc6172bfd1eb713cbde3189113f1e117
# machine: AMD EPYC, 2 cores, Linux 6.18.44-fc-v3296, Python 3.11.7
# the best trial of study 'pmc-heu-100k': trial 12, validation detection rate 0.2004 at 100000 env steps
# train it: python -m sb3_pmc.train --env FugitiveEscape-v0 -conf best_pmc-heu-100k.yml
FugitiveEscape-v0:
  batch_size: 512
  buffer_size: 200000
  env_kwargs: {}
  gamma: 0.97
  gradient_steps: 4
  learning_rate: 0.00047733935813677617
  learning_starts: 10000
  max_grad_norm: 0.5
  n_envs: 8
  n_timesteps: 1500000
  noise_std: 0.39646453828802
  noise_type: normal
  normalize_rewards: false
  policy: MlpPolicy
  policy_delay: 1
  policy_kwargs:
    activation_fn: torch.nn.ReLU
    features_extractor: {filter_checkpoint: pretrained/pmc_heuristic.pt, variant: filter}
    net_arch:
      pi: [128, 128]
      qf: [128, 128, 128]
  target_policy_noise: 0.0
  tau: 0.005
  train_freq: 64
