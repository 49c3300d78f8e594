# Lite recipe: the r2c-lite model (3-level NAFNet, width 16, 0.44 M parameters) trained on a 2-core CPU in
# about 40 minutes (5000 steps at ~2.2 steps/s with one torch thread). This is the recipe behind
# export/r2c-lite-libero.onnx, made with:
#   r2c libero record --out datasets/libero-train --episodes 40 --frames 30 --size 128 128 --init-states 0-39 --seed 1
#   r2c build-pairs --root datasets/libero-train --out datasets/libero-train-pairs --degradation mix --workers 2 --seed 0
#   r2c train recipes/lite.yaml --data.root=datasets/libero-train-pairs --trainer.default_root_dir=checkpoints/lite-libero
# Objective: Charbonnier + colour statistics (the paper's L_pix and L_col). The perceptual term is off so the
# recipe runs without VGG16 weights; with weights, add --model.lambda_per=0.1 (about 2x slower per step on a CPU).
name: lite
log: auto                        # wandb (offline unless logged in) + CSV; CSV only without wandb
seed_everything: 0
threads: 1                       # 2 torch threads on 2 busy cores ran 10x slower (0.2 vs 2.2 steps/s here)
trainer:
  accelerator: auto
  devices: 1
  max_steps: 5000                # ~0.45 s/step on a 2-core CPU (batch 8, 96x96 crops) -> ~40 min + validation
  val_check_interval: 1000       # steps, counted across epochs (check_val_every_n_epoch: null)
  check_val_every_n_epoch: null
  num_sanity_val_steps: 1
  log_every_n_steps: 50
  gradient_clip_val: 0.01        # NAFNet recipe: gradient-norm clip 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: true
model:
  net: r2c-lite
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
