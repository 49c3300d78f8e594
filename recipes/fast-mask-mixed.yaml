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
base: fast-mask.yaml               # every other key as there
name: fast-mask-mixed
trainer:
  max_steps: 3000
  val_check_interval: 1000
model:
  lr: 3.0e-4                     # a continuation: AdamW, betas (0.9, 0.9), cosine per step to 1e-7
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-b-shade-s0]
  mix_root: [datasets/posed224-s20, datasets/posed224-s20-sl]   # posed-view pairs of all four suites
  mix_share: 0.5                 # half the training pairs are RestorePipeline's own re-renders
