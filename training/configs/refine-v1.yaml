# The shipped model (models/brushflow-refine-v1.onnx): Table 1 weights as the starting point.
train: /tmp/bf_dataset/train
val: /tmp/bf_dataset/val
ckpt_dir: /tmp/bf_ckpt/refine-v1
steps: 3000
batch: 4
lr: 0.001
lr_final: 0.0001
threads: 1
seed: 1
width: [24, 32, 48, 64]
style_side: 128
weights: {rec: 1.0, geo: 0.5, style: 0.1, temp: 0.3, remap: 0.2}
log_every: 10
val_every: 200
ckpt_every: 50
