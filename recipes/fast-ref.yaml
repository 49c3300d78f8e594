# Reference-guided recipe: r2c-fast-ref (r2c-fast's layout taking the re-render, its valid mask and a reference
# frame of the training camera; 0.44 M parameters) on 224x224 LIBERO pairs whose references are frames of other
# episodes of the same task (70 %), of an unrelated task (15 %) or none (15 %). The network starts as the
# reference fill of the holes (zero-initialised ending) and learns corrections. The recipe behind
# export/r2c-fast-ref-libero.onnx; data (tasks 0-7 of each allowed suite, initial states 0-2; tasks 8-9 are never
# recorded, they are the held-out check):
#   r2c libero record --out datasets/libero224-a --suites libero_spatial libero_object --tasks 0-7 \
#       --init-states 0-2 --episodes 48 --frames 20 --size 224 224 --seed 11
#   r2c libero record --out datasets/libero224-b --suites libero_goal libero_10 --tasks 0-7 \
#       --init-states 0-2 --episodes 48 --frames 20 --size 224 224 --seed 12
# The shipped model was trained in three runs, each starting from the previous run's exported weights:
#   1. 8000 steps from scratch on `r2c build-pairs --root datasets/libero224-a --out datasets/pairs224-a --workers 2
#      --seed 0` (and -b), without data.shading (~70 min of one core beside a second run):
#        r2c train recipes/fast-ref.yaml --data.root=[datasets/pairs224-a,datasets/pairs224-b] \
#            --data.shading=false --trainer.default_root_dir=checkpoints/fast-ref-libero
#   2. 10 000 more steps on the same stores (~75 min beside a second training):
#        ... --model.init_weights=export/r2c-fast-ref-libero.onnx --model.lr=5e-4 --trainer.max_steps=10000
#   3. 6000 more steps with this file's data (eight stores with sub-pixel colour and view shading, and the
#      reference's shading on the inputs as RestorePipeline gives it; ~65 min, 35 of them beside a second run):
#        for s in 0 1 2 3; do for p in a b; do r2c build-pairs --root datasets/libero224-$p \
#            --out datasets/pairs224-$p-shade-s$s --workers 2 --seed $s --interpolation bilinear --view-shading 0.6
#        done; done
#        r2c train recipes/fast-ref.yaml --model.init_weights=export/r2c-fast-ref-libero.onnx --model.lr=5e-4 \
#            --trainer.max_steps=6000 --trainer.default_root_dir=checkpoints/fast-ref-shade
name: fast-ref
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
  net: r2c-fast-ref
  lambda_pix: 1.0                # Charbonnier (eps 1e-3): the fidelity anchor
  lambda_col: 0.5                # colour statistics: global colour casts of a moved camera
  rho: 0.5
  lambda_per: 0.0                # no VGG16 weights on these machines; add 0.1 with weights on a GPU
  lambda_ssim: 0.5               # 1 - SSIM: keeps the copied reference sharp instead of averaging it away
  lr: 1.0e-3                     # NAFNet recipe: AdamW 1e-3, betas (0.9, 0.9), cosine per step to 1e-7
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 6
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-a-shade-s1, datasets/pairs224-a-shade-s2,
         datasets/pairs224-a-shade-s3, datasets/pairs224-b-shade-s0, datasets/pairs224-b-shade-s1,
         datasets/pairs224-b-shade-s2, datasets/pairs224-b-shade-s3]
  crop_size: 128                 # of 224x224 frames: room to compare the reference with the valid pixels
  batch_size: 8
  val_batch_size: 8
  num_workers: 1
  hflip: true
  vflip: false
  max_val_pairs: 64
  shading: true                  # inputs get the reference's shading (behind the agreement gate), as at run time
