"""Pure-numpy reference of the glue between the prior's ONNX pieces (what the Rust side will do).

Tensors are float32 numpy arrays (N, C, H, W). The pieces (export.py) are
  encoder  img (1,3,H,W) -> feat (1,4,H,W)                         run on I0 and on I1
  block0   img0, img1, feat0, feat1 (at H/s0 x W/s0), timestep (filled with t)
           -> out_flow, out_mask, out_feat (1,4|1|8, H/s0, W/s0)
  block{i} warped0, warped1, wfeat0, wfeat1, timestep, in_mask, in_feat, in_flow (at H/s_i x W/s_i)
           -> out_flow, out_mask, out_feat
and the glue, per block i with s = s_i ((16, 8, 4, 2, 1) / scale):
  in : every full-resolution input downsampled by `resize(x, 1/s)`; the current flow also divided
       by s; block i > 0 inputs are the frames and encoder features backward-warped by the current
       flow (channels 0-1 for I0 / feat0, 2-3 for I1 / feat1), the previous mask logit and feat.
  out: `resize(y, s)`; flow times s is ADDED to the current flow (block 0: is the flow); the mask
       logit and the features REPLACE the previous ones.
  end: m = sigmoid(mask logit); image = m * warp(I0, flow[0:2]) + (1 - m) * warp(I1, flow[2:4]).

resize = torch's bilinear F.interpolate(scale_factor=f, align_corners=False): output size
floor(in * f); source coordinate (d + 0.5) / f - 0.5, clamped below at 0; the upper neighbour
index clamped to in - 1. For the factors used here (powers of two): downsampling by k averages
the 2x2 pixels at k*d + k/2 - 1 and k*d + k/2; upsampling by k interpolates with weights
(2j + 1) / (2k) - 1/2 of the phase j, edges replicated.

warp = grid_sample(align_corners=True, padding_mode='border', bilinear): the value at p + flow(p),
the coordinate clamped to [0, W-1] x [0, H-1] before interpolation.
"""
import numpy as np

BASE_SCALES = (16.0, 8.0, 4.0, 2.0, 1.0)


def scales_for(scale=1.0):
    return tuple(s / scale for s in BASE_SCALES)


def _axis_weights(n_in, factor):
    n_out = int(np.floor(n_in * factor))
    d = np.arange(n_out, dtype=np.float64)
    src = np.maximum((d + 0.5) / factor - 0.5, 0.0)
    i0 = np.floor(src).astype(np.int64)
    i0 = np.minimum(i0, n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    lam = (src - i0).astype(np.float32)
    return i0, i1, lam


def resize(x, factor):
    """Bilinear resize of (N, C, H, W) by `factor`, torch align_corners=False semantics."""
    if factor == 1.0:
        return x
    x = np.asarray(x, np.float32)
    y0, y1, ly = _axis_weights(x.shape[2], factor)
    x0, x1, lx = _axis_weights(x.shape[3], factor)
    # horizontal first, then vertical: torch's operation order (differences stay at 1 ulp)
    cols = x[:, :, :, x0] * (1 - lx) + x[:, :, :, x1] * lx
    return (cols[:, :, y0, :] * (1 - ly)[:, None] + cols[:, :, y1, :] * ly[:, None]).astype(np.float32)


def warp(x, flow):
    """Backward warp of (N, C, H, W) by a (N, 2, H, W) flow in pixels, border clamp, bilinear."""
    n, c, h, w = x.shape
    gy, gx = np.meshgrid(np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32), indexing="ij")
    out = np.empty_like(x, dtype=np.float32)
    for b in range(n):
        px = np.clip(gx + flow[b, 0], 0.0, w - 1.0)
        py = np.clip(gy + flow[b, 1], 0.0, h - 1.0)
        x0 = np.floor(px).astype(np.int64)
        y0 = np.floor(py).astype(np.int64)
        ax = (px - x0).astype(np.float32)
        ay = (py - y0).astype(np.float32)
        x1 = np.minimum(x0 + 1, w - 1)
        y1 = np.minimum(y0 + 1, h - 1)
        v = x[b]
        top = v[:, y0, x0] * (1 - ax) + v[:, y0, x1] * ax
        bot = v[:, y1, x0] * (1 - ax) + v[:, y1, x1] * ax
        out[b] = top * (1 - ay) + bot * ay
    return out


def sigmoid(x):
    return (1.0 / (1.0 + np.exp(-x.astype(np.float64)))).astype(np.float32)


BLOCK0_INPUTS = ("img0", "img1", "feat0", "feat1", "timestep")
BLOCKN_INPUTS = ("warped0", "warped1", "wfeat0", "wfeat1", "timestep", "in_mask", "in_feat", "in_flow")
BLOCK_OUTPUTS = ("out_flow", "out_mask", "out_feat")


def run_pipeline(pieces, img0, img1, t, scale=1.0, record=None):
    """Runs the whole prior from its pieces.

    pieces: callable(name, dict of named float32 inputs) -> dict of named outputs, name in
            'encoder', 'block0'..'block4' (e.g. onnxruntime sessions, or tract later).
    img0, img1: (1, 3, H, W) float32 in [0, 1]; t: float.
    record: optional dict, filled with every piece's inputs and outputs (for goldens).
    Returns dict image, flow, mask (sigmoid), mask_logit."""
    img0 = np.asarray(img0, np.float32)
    img1 = np.asarray(img1, np.float32)

    def call(name, ins):
        outs = pieces(name, ins)
        if record is not None:
            record[name] = {"in": ins, "out": outs}
        return outs

    f0 = call("encoder", {"img": img0})["feat"]
    f1 = pieces("encoder", {"img": img1})["feat"]
    if record is not None:
        record["encoder_1"] = {"in": {"img": img1}, "out": {"feat": f1}}
    flow = mask = feat = None
    for i, s in enumerate(scales_for(scale)):
        if i == 0:
            full = {"img0": img0, "img1": img1, "feat0": f0, "feat1": f1}
        else:
            a, b = flow[:, 0:2], flow[:, 2:4]
            full = {"warped0": warp(img0, a), "warped1": warp(img1, b),
                    "wfeat0": warp(f0, a), "wfeat1": warp(f1, b), "in_mask": mask, "in_feat": feat}
        ins = {k: resize(v, 1.0 / s) for k, v in full.items()}
        ins["timestep"] = np.full((1, 1) + ins["warped0" if i else "img0"].shape[2:], t, np.float32)
        if flow is not None:
            ins["in_flow"] = (resize(flow, 1.0 / s) * np.float32(1.0 / s)).astype(np.float32)
        outs = call(f"block{i}", ins)
        d = resize(outs["out_flow"], s) * np.float32(s)
        mask = resize(outs["out_mask"], s)
        feat = resize(outs["out_feat"], s)
        flow = d if flow is None else flow + d
    m = sigmoid(mask)
    image = m * warp(img0, flow[:, 0:2]) + (1 - m) * warp(img1, flow[:, 2:4])
    return {"image": image, "flow": flow, "mask": m, "mask_logit": mask}
