# The slimmer faster reference-guided restorer: r2c-fast4s-ref (r2c-fast4-ref with a 1x1 intro, one block per
# encoder level and one middle block; 0.77x its ONNX Runtime time at 224x224), warm-started from the shipped
# r2c-fast4-ref model (r2c.model.slim_state keeps the blocks both have and intro's centre taps) and fine-tuned on
# the same data as recipes/fast4-ref-mixed.yaml (three quarters posed-view pairs, a quarter shaded demo-frame
# pairs). The run:
#   r2c train recipes/fast4s-ref-mixed.yaml
# Judge it on camera-shift views (r2c eval datasets/shifts-dev224 ...), never on the pairs' validation.
base: fast4-ref-mixed.yaml          # every other key as there
name: fast4s-ref-mixed
trainer:
  max_steps: 8000
model:
  net: r2c-fast4s-ref
  init_weights: export/r2c-fast4-ref-libero.onnx
  lr: 5.0e-4
data:
  root: [datasets/pairs224-a-shade-s0, datasets/pairs224-b-shade-s0]
