# v4b: v4 with the feature term 10x stronger (perc 1.0: ~20-30x L_rec at the start), 600 steps.
# Generator v4 (issue 20): v3's network and inputs, re-cached at the current composite (the
# large-motion work changed the composite and its masks since v3's cache: inputs hash moved),
# fine-tuned from v3's exported step with a VGG-16 feature-reconstruction term (perc,
# losses.PerceptualLoss) beside L_rec: v2 / v3, trained on pixel L1 alone, gained PSNR over the
# prior (+1.1 dB on dev) but lost LPIPS against it (0.0626 -> 0.0672): L1 averages texture away.
# Checkpoints are chosen on the pool's validation split by LPIPS-alex (select: lpips), never on dev.
train: [/work/data/bf2/ds4/cam-train, /work/data/bf2/ds4/sprites-train, /work/data/bf2/ds4/cam-styl-train]
val: [/work/data/bf2/ds4/cam-val, /work/data/bf2/ds4/sprites-val]
ckpt_dir: /work/data/bf2/ckpt/unet-v4b
in_channels: 29
steps: 600
batch: 4
patch: 128
lr: 0.0002
lr_final: 0.00001
warmup: 50
threads: 2
seed: 5
widths: [16, 32, 64, 160, 320, 512]
style_side: 96
style_every: 8
# perc 0.1: at the start the feature term is ~10x the pixel L1, so 0.1 puts the two alike.
weights: {rec: 1.0, perc: 1.0, style: 0.005, temp: 0.3, geo: 0.01, remap: 0.02}
select: lpips
log_every: 10
val_every: 150
ckpt_every: 50
val_at_start: true
init_from: /work/data/bf2/ckpt/unet-v3/step1500.pt
keep_step: false
