# The shipped r2c-fast4s-ref weights: recipes/fast4s-ref-mixed.yaml's 8000-step run continued for 12000 steps at a
# lower learning rate (3e-4 cosine) on the same data. Run recipes/fast4s-ref-mixed.yaml first, then:
#   r2c train recipes/fast4s-ref-mixed-c.yaml
#   r2c export onnx checkpoints/fast4s-ref-mixed-c/last.ckpt --out export/r2c-fast4s-ref-libero.onnx --optimize
# (the shipped file was continued from that run's export, the same weights as its last.ckpt).
# Judge it on camera-shift views (r2c eval datasets/shifts-dev224 ...), never on the pairs' validation.
base: fast4s-ref-mixed.yaml         # every other key as there
name: fast4s-ref-mixed-c
trainer:
  max_steps: 12000
model:
  init_weights: checkpoints/fast4s-ref-mixed/last.ckpt
  lr: 3.0e-4
