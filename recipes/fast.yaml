# Fast recipe: the r2c-fast model (r2c-lite's layout on 2x2 pixel-unshuffled input, 0.44 M parameters), the
# preset that meets the runtime's 30 ms budget at 224x224 on a 2-core CPU. Each step costs ~1/3 of an r2c-lite
# step, so the same ~40 minutes of CPU buys 15000 steps. This is the recipe behind export/r2c-fast-libero.onnx,
# trained on the same pairs as the lite model (see recipes/lite.yaml for the record / build-pairs commands):
#   r2c train recipes/fast.yaml --data.root=datasets/libero-train-pairs --trainer.default_root_dir=checkpoints/fast-libero
# Objective as lite.yaml: Charbonnier + colour statistics, no perceptual term (no VGG16 weights needed).
name: fast
log: auto                        # wandb (offline unless logged in) + CSV; CSV only without wandb
seed_everything: 0
threads: 1                       # 2 torch threads on 2 busy cores ran 10x slower (0.2 vs 2.2 steps/s here)
trainer:
  accelerator: auto
  devices: 1
  max_steps: 15000               # ~0.15 s/step on a 2-core CPU (batch 8, 96x96 crops) -> ~40 min + validation
  val_check_interval: 2500       # steps, counted across epochs (check_val_every_n_epoch: null)
  check_val_every_n_epoch: null
  num_sanity_val_steps: 1
  log_every_n_steps: 50
  gradient_clip_val: 0.01        # NAFNet recipe: gradient-norm clip 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: true
model:
  net: r2c-fast
  lambda_pix: 1.0                # Charbonnier (eps 1e-3): the fidelity anchor
  lambda_col: 0.5                # colour statistics: global colour casts and contrast of re-rendered views
  rho: 0.5                       # its L1 part; Charbonnier already covers per-pixel error, so a half weight
  lambda_per: 0.0
  lr: 1.0e-3                     # NAFNet recipe: AdamW 1e-3, betas (0.9, 0.9), cosine per step to 1e-7
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 6
data:
  root: datasets/examples-pairs
  crop_size: 96                  # 96x96 crops of 128x128 frames: ~1.8x cheaper than 128; 12x12 at the 1/8 bottleneck
  batch_size: 8
  val_batch_size: 8
  num_workers: 1                 # PNG decoding is ~5% of a step; one worker keeps a core for the maths
  hflip: true
  vflip: false                   # tabletop views have a fixed "up"
  max_val_pairs: 64
