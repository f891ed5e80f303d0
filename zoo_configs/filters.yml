# Filter training, one block per architecture (python -m sb3_pmc.fit_filter --model NAME).
# Read with yaml.safe_load only, never eval(); checked by sb3_pmc.filters.fit.load_filter_config.
# Keys: hparams (constructor arguments of the architecture), epochs, batch_size, lr,
# weight_decay, patience (epochs without a better validation NLL before stopping) and
# val_fraction (share of the training episodes held out, whole episodes).
# Floats need a dot or !!float: PyYAML reads a bare 1e-3 as a string.
# Override from the command line: --params lr:5e-4 hparams.hidden:24 epochs:20

# Adam lr 1e-3, weight decay 1e-4, batch 128 for every model, as published.
pmc:
  # published: hidden 16, 8 Gaussians, 200 epochs
  hparams: {hidden: 16}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

fc:
  # published: hidden 32
  hparams: {hidden: 32}
  epochs: 200
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 20
  val_fraction: 0.1

# The sequence models read 16-step windows of the whole team's observations; an epoch
# costs 10-20 times more CPU time than PMC's, so on a 2-core CPU they run 10 epochs (not the
# published 200) with patience 3. Pass --params epochs:200 patience:20 for the full schedule.
lstm:
  hparams: {hidden: 32}
  epochs: 10
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 3
  val_fraction: 0.1

gnn:
  hparams: {hidden: 32}
  epochs: 10
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 3
  val_fraction: 0.1

vrnn:
  # latent 8 and KL weight 0.01, as published
  hparams: {hidden: 32, latent: 8, kl_weight: 0.01}
  epochs: 10
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 3
  val_fraction: 0.1

vrnn_gnn:
  hparams: {hidden: 32, latent: 8, kl_weight: 0.01}
  epochs: 10
  batch_size: 128
  lr: !!float 1e-3
  weight_decay: !!float 1e-4
  patience: 3
  val_fraction: 0.1
