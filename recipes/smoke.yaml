# Smoke recipe: about a minute on 2 CPU cores including start-up. Checks that the whole training path works
# (data loading, loss, optimiser, validation metrics, grids, checkpoints, logging); the model it makes is not
# useful. No VGG weights needed (lambda_per = 0).
#   r2c train recipes/smoke.yaml [--data.root=DIR] [--trainer.default_root_dir=DIR]
name: smoke
log: auto                      # wandb (offline unless logged in) + CSV; CSV only without wandb
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  max_steps: 60
  val_check_interval: 30       # in steps (check_val_every_n_epoch: null makes it count across epochs)
  check_val_every_n_epoch: null
  limit_val_batches: 4
  num_sanity_val_steps: 0
  log_every_n_steps: 10
  gradient_clip_val: 0.01      # NAFNet recipe: clip the gradient norm at 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: false
model:
  net: r2c-tiny                # 2 levels, width 8, 20 k parameters
  lambda_pix: 1.0
  lambda_col: 0.5
  lambda_per: 0.0
  rho: 0.5
  lr: 1.0e-3
  grid_images: 4
data:
  root: datasets/examples-pairs
  crop_size: 64
  batch_size: 4
  val_batch_size: 4
  num_workers: 1
  max_val_pairs: 16
