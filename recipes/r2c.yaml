# R2C recipe: the paper's full objective, L = lambda_per L_per + lambda_col L_col + lambda_pix L_pix, on a GPU.
#   r2c train recipes/r2c.yaml --data.root=DIR [--trainer.devices=4 --trainer.strategy=ddp]
# NEEDS VGG16 ImageNet weights: torchvision's file vgg16-397923af.pth in $TORCH_HOME/hub/checkpoints/ (what
# torchvision.models.vgg16(weights="IMAGENET1K_V1") downloads), or model.vgg_weights_path. Without them the run stops
# before its first step and says where to put the file.
# Precision: bf16-mixed on GPUs that support it, else 16-mixed (chosen automatically); channels_last on CUDA.
name: r2c
log: auto
seed_everything: 0
trainer:
  accelerator: auto               # a GPU when there is one (the recipe is sized for one)
  devices: 1                     # batch_size below is per GPU: divide it by the GPU count to keep the recipe's batch
  max_steps: 100000              # half the NAFNet SIDD schedule (200k): pair stores are far smaller than SIDD
  val_check_interval: 2000
  check_val_every_n_epoch: null
  num_sanity_val_steps: 2
  log_every_n_steps: 50
  gradient_clip_val: 0.01        # NAFNet recipe
  gradient_clip_algorithm: norm
model:
  # r2c-small = the NAFNet SIDD layout at width 16 (7.4 M parameters, 4.1 GMACs at 256x256): a few ms per view
  # on a GPU. For a CPU/embedded deployment train r2c-lite with this objective: --model.net=r2c-lite.
  net: r2c-small
  # Loss weights. lambda_pix = 1 anchors fidelity (PSNR); lambda_col = 0.5 with rho = 0.5 adds the global colour
  # mean/std match (the re-render's colour shifts) and a little L1 on top of Charbonnier. lambda_per = 0.1: the
  # pre-ReLU VGG features below, each an L1 averaged over its elements (a_l / N_l), are roughly an order of
  # magnitude larger than the pixel L1 of a decent restoration, so 0.1 makes the perceptual term of the same order
  # as the pixel term instead of dominating it (GAN-based SR such as Real-ESRGAN uses 1.0 and accepts lower PSNR).
  # Raise it for sharper texture, lower it for PSNR. These are reasoned starting values, not tuned here: the build
  # machine has no VGG16 weights.
  lambda_pix: 1.0
  lambda_col: 0.5
  rho: 0.5
  lambda_per: 0.1
  # VGG16 layers, features before ReLU (BasicSR convention): conv1_2 and conv2_2 (edges, fine texture; weight
  # 0.1, as ESRGAN-family recipes weight their shallow layers) and conv3_3, conv4_3 (texture and local structure,
  # weight 1). conv5_3 is left out: at 256x256 it is a 16x16 semantic map that does little for restoration detail,
  # and stopping at conv4_3 skips the last VGG block.
  vgg_layers: [conv1_2, conv2_2, conv3_3, conv4_3]
  vgg_layer_weights: [0.1, 0.1, 1.0, 1.0]
  vgg_weights_path: null         # null = torchvision's cache
  lr: 1.0e-3                     # NAFNet recipe: AdamW 1e-3, betas (0.9, 0.9), per-step cosine to 1e-7
  betas: [0.9, 0.9]
  weight_decay: 0.0
  lr_min: 1.0e-7
  grid_images: 8
data:
  root: datasets/examples-pairs
  crop_size: 256                 # NAFNet recipe
  batch_size: 32                 # NAFNet recipe (width 32, single GPU equivalent)
  val_batch_size: 16
  num_workers: 8
  hflip: true
  vflip: false
  max_val_pairs: 256
