# Filter training, one block per architecture (python -m sb3_pmc.fit_filter --model NAME).
# Read with yaml.safe_load only, never eval(); checked by sb3_pmc.filters.fit.load_filter_config.
# Keys: hparams (constructor arguments of the architecture), epochs, batch_size, lr,
# weight_decay, patience (epochs without a better validation NLL before stopping) and
# val_fraction (share of the training episodes held out, whole episodes).
# A bare 1e-3 (a string to PyYAML) is read as the number wherever a number is expected
# (sb3_pmc.zoo.schema); !!float 1e-3 works too.
# Override from the command line: --params lr:5e-4 hparams.hidden:24 epochs:20

# Adam lr 1e-3, weight decay 1e-4, batch 128 for every model, as published.
pmc:
  # published: hidden 16, 8 Gaussians, 200 epochs. The authors' layout (models/decoder.py):
  # clip(linear, 0, 1) means, exp sigmas, one gate per head, one Linear(3, 16) per head on
  # the motion estimate, the prior network's own NLL added to the loss. Each ablation is one
  # switch, e.g. --params hparams.means:sigmoid (sigma:softplus, gate:scalar, motion:mlp,
  # prior_nll:false); the checkpoint records them. Departures for long gaps since the last
  # detection (docs/design.md): hparams.motion_input:estimate_last (the tables' departure row),
  # prior_input:start_dt|start_last|start_track|start_history, sigma_growth:true,
  # prior_detach:false, dt_input:log.
  hparams: {hidden: 16, means: clip, sigma: exp, gate: per_head, motion: linear, prior_nll: true}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

pmc_v1:
  # this package's first PMC (old checkpoints load as it): MLP branches, one scalar alpha,
  # sigmoid means, softplus sigmas, the combined NLL only
  hparams: {hidden: 16}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

fc:
  # published: hidden 32; means: the better of sigmoid and clip(linear, 0, 1) (the baseline
  # must be fair)
  hparams: {hidden: 32, means: sigmoid}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

# The sequence models read 16-step windows of the whole team's observations; an epoch
# costs 10-20 times more CPU time than PMC's. They run the published schedule too (200
# epochs, early stopping with patience 20); python -m sb3_pmc.bench filters fits them with
# fewer seeds (--seq-seeds) and resumes across sessions from its fit records.
lstm:
  hparams: {hidden: 32}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

gnn:
  hparams: {hidden: 32}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

vrnn:
  # latent 8 and KL weight 0.01, as published
  hparams: {hidden: 32, latent: 8, kl_weight: 0.01}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

vrnn_gnn:
  hparams: {hidden: 32, latent: 8, kl_weight: 0.01}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1
