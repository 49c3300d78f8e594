# Image-only recipe with the valid mask: r2c-fast-mask (r2c-fast's layout taking the re-render and its valid
# mask; the holes are filled in-graph by push-pull before the network, which learns corrections). Same pairs and
# settings as recipes/fast-ref.yaml (their references are not used); the recipe behind the retrained image-only
# model. CPU time: ~70 min of one core for 8000 steps.
#   r2c train recipes/fast-mask.yaml --trainer.default_root_dir=checkpoints/fast-mask-libero
# The shipped model continued this run from its exported weights for 10 000 more steps (~75 min beside a second
# training; the checkpoint of the first run is not needed):
#   r2c train recipes/fast-mask.yaml --model.init_weights=export/r2c-fast-mask-libero.onnx --model.lr=5e-4 \
#       --trainer.max_steps=10000 --trainer.default_root_dir=checkpoints/fast-mask-libero-ft
name: fast-mask
log: auto                        # wandb (offline unless logged in) + CSV; CSV only without wandb
seed_everything: 0
threads: 1                       # one torch thread: 2-core machines run two trainings or training + tests
trainer:
  accelerator: auto
  devices: 1
  max_steps: 8000                # started at 12000, resumed at step 4000 with --trainer.max_steps=8000
  val_check_interval: 2000       # steps, counted across epochs (check_val_every_n_epoch: null)
  check_val_every_n_epoch: null
  num_sanity_val_steps: 1
  log_every_n_steps: 50
  gradient_clip_val: 0.01        # NAFNet recipe: gradient-norm clip 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: false
model:
  net: r2c-fast-mask
  lambda_pix: 1.0                # Charbonnier (eps 1e-3): the fidelity anchor
  lambda_col: 0.5                # colour statistics: global colour casts of a moved camera
  rho: 0.5
  lambda_per: 0.0                # no VGG16 weights on these machines; add 0.1 with weights on a GPU
  lambda_ssim: 0.5               # 1 - SSIM: structure, so the fill is not averaged into blur
  lr: 1.0e-3                     # NAFNet recipe: AdamW 1e-3, betas (0.9, 0.9), cosine per step to 1e-7
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 6
data:
  root: [datasets/pairs224-a, datasets/pairs224-b]
  crop_size: 128                 # of 224x224 frames
  batch_size: 8
  val_batch_size: 8
  num_workers: 1
  hflip: true
  vflip: false
  max_val_pairs: 64
  references: false              # the model takes no reference: do not decode the pairs' reference PNGs
