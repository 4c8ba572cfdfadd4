# Generator v3 (issue 20): v2 + the stroke targets as U-Net inputs (channels 24-28: E_target,
# D* cos/sin 2theta, T*/8, weight; src/model/unet.rs), with L_geo (eq. 13) and L_remap (eq. 20)
# against those interpolated targets (not the truth's own edges). Fine-tuned from v2's best.pt:
# the stem's weights for the five new channels start at zero, so step 0 is v2 (val_at_start).
# Data: `brushflow dataset --prior` (v3 layout) over v2's renders (training/README.md).
train: [/work/data/bf2/ds3/cam-train, /work/data/bf2/ds3/sprites-train, /work/data/bf2/ds3/cam-styl-train]
val: [/work/data/bf2/ds3/cam-val, /work/data/bf2/ds3/sprites-val]
ckpt_dir: /work/data/bf2/ckpt/unet-v3
in_channels: 29
steps: 1500
batch: 4
patch: 128
lr: 0.0002
lr_final: 0.00001
warmup: 50
threads: 2
seed: 3
widths: [16, 32, 64, 160, 320, 512]
style_side: 96
style_every: 8
# geo, remap: small. Measured on the validation crops at step 0 (v2), eq. 13 with the soft-edge
# surrogate is 0.085 for v2's output and 0.093 for the truth itself (the remap term 0.048 both):
# the surrogates do not prefer the truth, so they stay ~10% of L_rec (0.010) and the stroke
# targets act mostly through the inputs.
weights: {rec: 1.0, style: 0.005, temp: 0.3, geo: 0.01, remap: 0.02}
log_every: 10
val_every: 250
ckpt_every: 50
val_at_start: true
init_from: /work/data/bf2/ckpt/unet-v2/best.pt
keep_step: false
