# The image-only model continued on demo-frame pairs mixed half and half with posed-view pairs (RestorePipeline's
# own re-renders of moved-camera views of the training tasks 0-7 in all four suites; docs/build-pairs.md, "Pairs
# from posed views" and "Run 2c"). The shipped export/r2c-fast-mask-libero.onnx is the 0.2.0 image-only model
# continued with this recipe twice, each run starting from the previous run's exported weights (39 and 24 min of one
# core, beside a closed-loop benchmark and pose runs):
#   r2c train recipes/fast-mask-mixed.yaml --model.init_weights=<0.2.0's r2c-fast-mask-libero.onnx> \
#       --name=fast-mask-mixed
#   r2c export onnx checkpoints/fast-mask-mixed/last.ckpt --out checkpoints/fast-mask-mixed/fast-mask-mixed-3k.onnx
#   r2c train recipes/fast-mask-mixed.yaml --model.init_weights=checkpoints/fast-mask-mixed/fast-mask-mixed-3k.onnx \
#       --model.lr=2.0e-4 --name=fast-mask-mixed-c
#   r2c export onnx checkpoints/fast-mask-mixed-c/last.ckpt --out export/r2c-fast-mask-libero.onnx --optimize
# Judged on camera-shift views (r2c eval datasets/shifts-dev224 --family shift), not on the pairs' validation.
name: fast-mask-mixed
log: auto                        # wandb (offline unless logged in) + CSV; CSV only without wandb
seed_everything: 0
threads: 1                       # one torch thread: 2-core machines run two trainings or training + tests
trainer:
  accelerator: auto
  devices: 1
  max_steps: 3000
  val_check_interval: 1000       # steps, counted across epochs (check_val_every_n_epoch: null)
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
  lr: 3.0e-4                     # a continuation: AdamW, betas (0.9, 0.9), cosine per step to 1e-7
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 6
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-b-shade-s0]
  mix_root: [datasets/posed224-s20, datasets/posed224-s20-sl]   # posed-view pairs of all four suites
  mix_share: 0.5                 # half the training pairs are RestorePipeline's own re-renders
  crop_size: 128                 # of 224x224 frames
  batch_size: 8
  val_batch_size: 8
  num_workers: 1
  hflip: true
  vflip: false
  max_val_pairs: 64
  references: false              # the model takes no reference: do not decode the pairs' reference PNGs
