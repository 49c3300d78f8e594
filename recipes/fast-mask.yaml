# Image-only recipe with the valid mask: r2c-fast-mask (r2c-fast's layout taking the re-render and its valid
# mask; the holes are filled in-graph by push-pull before the network, which learns corrections). The same
# recordings as recipes/fast-ref.yaml (their references are not used); the recipe behind the shipped image-only
# model, which was trained in three runs (each starting from the previous run's exported weights):
#   1. 8000 steps from scratch on datasets/pairs224-a and -b (r2c build-pairs --root datasets/libero224-a
#      --out datasets/pairs224-a --workers 2 --seed 0, and -b; ~70 min of one core):
#        r2c train recipes/fast-mask.yaml --data.root=[datasets/pairs224-a,datasets/pairs224-b] \
#            --trainer.default_root_dir=checkpoints/fast-mask-libero
#   2. 10 000 more steps on the same stores (~75 min beside a second training):
#        ... --model.init_weights=export/r2c-fast-mask-libero.onnx --model.lr=5e-4 --trainer.max_steps=10000
#   3. 5000 more steps on the eight stores of data.root below (sub-pixel colour and view shading; ~37 min beside a
#      second training):
#        for s in 0 1 2 3; do for p in a b; do r2c build-pairs --root datasets/libero224-$p \
#            --out datasets/pairs224-$p-shade-s$s --workers 2 --seed $s --interpolation bilinear --view-shading 0.6
#        done; done
#        r2c train recipes/fast-mask.yaml --model.init_weights=export/r2c-fast-mask-libero.onnx --model.lr=5e-4 \
#            --trainer.max_steps=5000 --trainer.default_root_dir=checkpoints/fast-mask-shade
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
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-a-shade-s1, datasets/pairs224-a-shade-s2,
         datasets/pairs224-a-shade-s3, datasets/pairs224-b-shade-s0, datasets/pairs224-b-shade-s1,
         datasets/pairs224-b-shade-s2, datasets/pairs224-b-shade-s3]
  crop_size: 128                 # of 224x224 frames
  batch_size: 8
  val_batch_size: 8
  num_workers: 1
  hflip: true
  vflip: false
  max_val_pairs: 64
  references: false              # the model takes no reference: do not decode the pairs' reference PNGs
