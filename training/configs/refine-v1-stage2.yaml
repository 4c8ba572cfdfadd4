# Stage 2 of the shipped model: continues refine-v1 (Table 1 weights) from its checkpoint with
# L_geo and L_remap scaled by 1/10. Reason: with the smooth surrogates, L_geo (soft edges vs
# binary Canny) and L_remap are ~10x L_rec on the composite itself, so with Table 1's weights
# the validation L1 got worse than the composite's between steps 100 and 200.
train: /tmp/bf_dataset/train
val: /tmp/bf_dataset/val
ckpt_dir: /tmp/bf_ckpt/refine-v1-stage2
init_from: /tmp/bf_ckpt/refine-v1/last.pt
steps: 600
batch: 4
lr: 0.0005
lr_final: 0.00005
threads: 1
seed: 1
width: [24, 32, 48, 64]
style_side: 96
style_every: 4
weights: {rec: 1.0, geo: 0.05, style: 0.1, temp: 0.3, remap: 0.02}
log_every: 10
val_every: 50
ckpt_every: 10
