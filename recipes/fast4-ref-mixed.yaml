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
base: fast-ref-mixed.yaml           # every other key as there
name: fast4-ref-mixed
trainer:
  max_steps: 24000
model:
  net: r2c-fast4-ref
