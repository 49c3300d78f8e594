# The shipped reference-guided weights (export/r2c-fast-ref-libero.onnx): recipes/fast-ref-mixed.yaml's run 2b
# continued on demo-frame pairs mixed half and half with posed-view pairs of all four suites (RestorePipeline's own
# re-renders of moved-camera views of the training tasks 0-7; docs/build-pairs.md, "Pairs from posed views"), the
# schedule that lifted the image-only model (recipes/fast-mask-mixed.yaml): 3000 steps at 3e-4, then 3000 more at
# 2e-4 from that run's export (~30 + ~35 min of one core beside pose runs):
#   git show <run 2b's commit>:export/r2c-fast-ref-libero.onnx > /tmp/r2c-fast-ref-2b.onnx
#   r2c train recipes/fast-ref-mixed-4s.yaml --model.init_weights=/tmp/r2c-fast-ref-2b.onnx
#   r2c export onnx checkpoints/fast-ref-mixed-4s/last.ckpt --out checkpoints/fast-ref-mixed-4s/3k.onnx
#   r2c train recipes/fast-ref-mixed-4s.yaml --model.init_weights=checkpoints/fast-ref-mixed-4s/3k.onnx \
#       --model.lr=2.0e-4 --name=fast-ref-mixed-4s-c
#   r2c export onnx checkpoints/fast-ref-mixed-4s-c/last.ckpt --out export/r2c-fast-ref-libero.onnx --optimize
# Judged on camera-shift views (r2c eval datasets/shifts-dev224 --fallback-model export/r2c-fast-mask-libero.onnx
# --family shift), never on the pairs' validation.
base: fast-ref-mixed.yaml            # every other key as there
name: fast-ref-mixed-4s
trainer:
  max_steps: 3000
  val_check_interval: 1000
model:
  lr: 3.0e-4
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-b-shade-s0]
  mix_root: [datasets/posed224-s20, datasets/posed224-s20-sl]   # posed-view pairs of all four suites
  mix_share: 0.5                     # half the training pairs are RestorePipeline's own re-renders
