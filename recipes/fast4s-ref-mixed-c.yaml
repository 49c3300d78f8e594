# The shipped r2c-fast4s-ref weights: recipes/fast4s-ref-mixed.yaml's 8000-step run continued for 12000 steps at a
# lower learning rate (3e-4 cosine) on the same data. Run recipes/fast4s-ref-mixed.yaml first, then:
#   r2c train recipes/fast4s-ref-mixed-c.yaml
#   r2c export onnx checkpoints/fast4s-ref-mixed-c/last.ckpt --out export/r2c-fast4s-ref-libero.onnx --optimize
# (the shipped file was continued from that run's export, the same weights as its last.ckpt).
# Judge it on camera-shift views (r2c eval datasets/shifts-dev224 ...), never on the pairs' validation.
name: fast4s-ref-mixed-c
log: auto
seed_everything: 0
threads: 1
trainer:
  accelerator: auto
  devices: 1
  max_steps: 12000
  val_check_interval: 2000
  check_val_every_n_epoch: null
  num_sanity_val_steps: 1
  log_every_n_steps: 50
  gradient_clip_val: 0.01
  gradient_clip_algorithm: norm
  enable_progress_bar: false
model:
  net: r2c-fast4s-ref
  init_weights: checkpoints/fast4s-ref-mixed/last.ckpt
  lambda_pix: 1.0
  lambda_col: 0.5
  rho: 0.5
  lambda_per: 0.0
  lambda_ssim: 0.5
  lr: 3.0e-4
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
