# Generator v2, stage 1 (issue 20): the U-Net on the motion prior, L_rec + L_style + L_temp
# (L_geo and L_remap join in stage 2, when the samples carry the interpolated stroke targets).
# Data: `brushflow dataset --prior` over the training renders (training/README.md, "v2 recipe").
train: [/work/data/bf2/ds/cam-train, /work/data/bf2/ds/sprites-train, /work/data/bf2/ds/cam-styl-train]
val: [/work/data/bf2/ds/cam-val, /work/data/bf2/ds/sprites-val]
ckpt_dir: /work/data/bf2/ckpt/unet-v2
steps: 2000
batch: 4
patch: 128
lr: 0.0005
lr_final: 0.00002
warmup: 100
threads: 2
seed: 1
widths: [16, 32, 64, 160, 320, 512]
style_side: 96
style_every: 8
# style: the relative Gram distance is ~0.08 even for the truth (keyframe Grams interpolated
# to t are not the truth's), 10-100x L_rec here: weighted down from Table 1's 0.1 so it does not
# pull away from the truth
weights: {rec: 1.0, style: 0.005, temp: 0.3}
log_every: 10
val_every: 250
ckpt_every: 50
# this run: started from a first run's step-250 weights (gate bias -6, which left it at the
# prior) with the gate bias reset to 0 and a fresh optimizer
init_from: /work/data/bf2/ckpt/stage0-gate-6-step250.pt
reset_gate: true
keep_step: false
