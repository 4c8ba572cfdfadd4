# The shipped model (models/brushflow-refine-v1.onnx): Table 1 weights as the starting point.
train: /tmp/bf_dataset/train
val: /tmp/bf_dataset/val
ckpt_dir: /tmp/bf_ckpt/refine-v1
steps: 1500
batch: 4
lr: 0.0005
lr_final: 0.00005
threads: 1
seed: 1
width: [24, 32, 48, 64]
style_side: 96
style_every: 4
weights: {rec: 1.0, geo: 0.5, style: 0.1, temp: 0.3, remap: 0.2}
log_every: 10
val_every: 100
ckpt_every: 10
