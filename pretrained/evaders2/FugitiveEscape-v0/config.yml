actor_learning_starts: 100000
batch_size: 256
buffer_size: 200000
env_kwargs: {n_evaders: 2}
gamma: 0.97
gradient_steps: 2
learning_rate: 0.0005
learning_starts: 10000
max_grad_norm: 0.5
n_envs: 8
n_timesteps: 300000
noise_std: 0.1
noise_type: normal
policy: MlpPolicy
policy_delay: 1
policy_kwargs:
  activation_fn: torch.nn.ReLU
  features_extractor: {append_last_detection: true, filter_checkpoint: runs/table3_evaders2/filters/pmc_heuristic.pt,
    offset_unit: 50.0, prior_action: top_gaussian, variant: filter}
  net_arch:
    pi: [64, 64]
    qf: [64, 64, 64]
  residual_scale: 0.2
  residual_squash: disc_st
residual_alpha: 2.5
target_policy_noise: 0.0
tau: 0.01
train_freq: 64
