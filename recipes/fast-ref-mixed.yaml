# recipes/fast-ref.yaml with three quarters of the training pairs from posed-view pairs: RestorePipeline's own
# re-renders of moved-camera views of the training tasks (docs/build-pairs.md, "Pairs from posed views"):
#   r2c libero shifts --out datasets/shifts-train-s20 --suites libero_object libero_goal --tasks 0-7 \
#       --init-states 20-39 --scenes 40 --families shift orbit distance yawpitch \
#       --displacements 0.1 0.2 0.3 0.5 0.7 0.9 --positions 2 --size 224 224 --seed 21 --references 2
#   r2c build-pairs --shift-set datasets/shifts-train-s20 --out datasets/posed224-s20 --workers 2 --seed 0
# The shipped export/r2c-fast-ref-libero.onnx is 0.2.0's model continued with this recipe for 2000 steps (run 2b of
# the ablation in docs/build-pairs.md, ~25 min of one core):
#   r2c train recipes/fast-ref-mixed.yaml --data.root=[datasets/pairs224-a-shade-s0,datasets/pairs224-b-shade-s0] \
#       --model.init_weights=export/r2c-fast-ref-libero.onnx --model.lr=5e-4 --trainer.max_steps=2000
# --data.mix_share=1.0 trains on the posed-view pairs alone, 0.0 on the demo-frame pairs alone (the ablation).
base: fast-ref.yaml                 # every other key as there
name: fast-ref-mixed
trainer:
  max_steps: 6000
data:
  mix_root: datasets/posed224-s20   # r2c build-pairs --shift-set (224x224, as data.root)
  mix_share: 0.75                   # three quarters of the training pairs are real re-renders
