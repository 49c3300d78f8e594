# The faster reference-guided restorer: r2c-fast4-ref (4x4 pixel-unshuffle, width 24; 0.63x r2c-fast-ref's ONNX
# Runtime time at 224x224) trained from scratch on recipes/fast-ref-mixed.yaml's data: three quarters posed-view
# pairs (real re-renders), a quarter shaded demo-frame pairs. Data commands: recipes/fast-ref.yaml (recordings,
# demo-frame stores) and recipes/fast-ref-mixed.yaml (the posed-view set and store). The run:
#   r2c train recipes/fast4-ref-mixed.yaml \
#       --data.root=[datasets/pairs224-a-shade-s0,datasets/pairs224-b-shade-s0]
# resumed after an interruption with the same command and --ckpt_path=last. The shipped
# export/r2c-fast4-ref-libero.onnx is that run's step-24000 export continued for 8000 steps:
#   r2c train recipes/fast4-ref-mixed.yaml --data.root=[datasets/pairs224-a-shade-s0,datasets/pairs224-b-shade-s0] \
#       --model.init_weights=STEP24000.onnx --model.lr=5e-4 --trainer.max_steps=8000 --name=fast4-ref-mixed-c
# Judge it on camera-shift views (r2c eval on the development sets of docs/build-pairs.md), never on the pairs'
# validation.
name: fast4-ref-mixed
log: auto
seed_everything: 0
threads: 1
trainer:
  accelerator: auto
  devices: 1
  max_steps: 24000
  val_check_interval: 2000
  check_val_every_n_epoch: null
  num_sanity_val_steps: 1
  log_every_n_steps: 50
  gradient_clip_val: 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: false
model:
  net: r2c-fast4-ref
  lambda_pix: 1.0
  lambda_col: 0.5
  rho: 0.5
  lambda_per: 0.0
  lambda_ssim: 0.5
  lr: 1.0e-3
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 6
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-a-shade-s1, datasets/pairs224-a-shade-s2,
         datasets/pairs224-a-shade-s3, datasets/pairs224-b-shade-s0, datasets/pairs224-b-shade-s1,
         datasets/pairs224-b-shade-s2, datasets/pairs224-b-shade-s3]
  mix_root: datasets/posed224-s20   # r2c build-pairs --shift-set (224x224, as data.root)
  mix_share: 0.75                   # three quarters of the training pairs are real re-renders
  crop_size: 128
  batch_size: 8
  val_batch_size: 8
  num_workers: 1
  hflip: true
  vflip: false
  max_val_pairs: 64
  shading: true
