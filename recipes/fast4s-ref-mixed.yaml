# The slimmer faster reference-guided restorer: r2c-fast4s-ref (r2c-fast4-ref with a 1x1 intro, one block per
# encoder level and one middle block; 0.77x its ONNX Runtime time at 224x224), warm-started from the shipped
# r2c-fast4-ref model (r2c.model.slim_state keeps the blocks both have and intro's centre taps) and fine-tuned on
# the same data as recipes/fast4-ref-mixed.yaml (three quarters posed-view pairs, a quarter shaded demo-frame
# pairs). The run:
#   r2c train recipes/fast4s-ref-mixed.yaml
# Judge it on camera-shift views (r2c eval datasets/shifts-dev224 ...), never on the pairs' validation.
name: fast4s-ref-mixed
log: auto
seed_everything: 0
threads: 1
trainer:
  accelerator: auto
  devices: 1
  max_steps: 8000
  val_check_interval: 2000
  check_val_every_n_epoch: null
  num_sanity_val_steps: 1
  log_every_n_steps: 50
  gradient_clip_val: 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: false
model:
  net: r2c-fast4s-ref
  init_weights: export/r2c-fast4-ref-libero.onnx
  lambda_pix: 1.0
  lambda_col: 0.5
  rho: 0.5
  lambda_per: 0.0
  lambda_ssim: 0.5
  lr: 5.0e-4
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 6
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-b-shade-s0]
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
