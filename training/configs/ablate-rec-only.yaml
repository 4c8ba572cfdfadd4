# Ablation: L_rec only (Table 5 row 1); equal, smaller step budget than the shipped model.
train: /tmp/bf_dataset/train
val: /tmp/bf_dataset/val
ckpt_dir: /tmp/bf_ckpt/ablate-rec-only
steps: 600
batch: 4
lr: 0.0005
lr_final: 0.00005
threads: 1
seed: 1
width: [24, 32, 48, 64]
style_side: 96
style_every: 4
weights: {rec: 1.0, geo: 0.0, style: 0.0, temp: 0.0, remap: 0.0}
log_every: 10
val_every: 200
ckpt_every: 50
