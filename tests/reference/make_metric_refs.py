#!/usr/bin/env python3
"""Reference metric values for tests/metrics_reference.rs (only numbers are stored, never images).

    python3 tests/reference/make_metric_refs.py [--dev ../shared/data/dev] [--out tests/reference/metric_refs.json]

For a few dev triplets of different sizes and content it scores the pairs (frame2 as the truth,
frame1 / frame3 as the "prediction": real, distinct images) with
  - ../shared/peers/score.py itself: psnr, ssim, sharpness (grad_energy ratio), lpips_alex;
  - scikit-image on BT.601 luma (float64, data range 255): ssim_y;
  - the PyTorch modules that models/export/export_lpips_vgg.py exported: lpips_export
    (LpipsAlexTaps, the network in models/lpips_alex.onnx), style_export (VggGram with the
    fp16-stored weights of models/vgg16_gram.onnx) and style_fp32 (VggGram with the fp32
    weights: what a training-side style loss in Python computes), both at longer side 256;
  - the resized image of the style distance: per-channel means of frame2 resized.
Needs torch, numpy, opencv-python-headless, scikit-image and the weights of ../shared/WEIGHTS.md.
"""
import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np
import torch
from skimage.metrics import structural_similarity

sys.dont_write_bytecode = True
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "models" / "export"))
import nets  # noqa: E402

ITEMS = ["anim_bbb_f0011", "stylized_fox_udnie_f0001", "paint_scream_pan", "anim_bbb_hd_f0033",
         "anim2d_synfig_eye_f0073", "real_fox_f0069"]


def luma(rgb):
    f = rgb.astype(np.float64)
    return 0.299 * f[..., 0] + 0.587 * f[..., 1] + 0.114 * f[..., 2]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dev", default=str(ROOT.parent / "shared" / "data" / "dev"))
    ap.add_argument("--peers", default=None, help="folder of score.py (default DEV/../../peers)")
    ap.add_argument("--out", default=str(ROOT / "tests" / "reference" / "metric_refs.json"))
    a = ap.parse_args()
    dev = Path(a.dev).resolve()
    peers = Path(a.peers) if a.peers else dev.parents[1] / "peers"
    sys.path.insert(0, str(peers))
    import score  # noqa: E402  (the independent scorer)

    torch.set_num_threads(2)
    lp = score.LPIPS("alex")
    alex = nets.LpipsAlexTaps().eval()
    vgg16 = nets.VggGram(fp16_weights=True).eval()
    vgg32 = nets.VggGram(fp16_weights=False).eval()
    pairs = []
    with torch.no_grad():
        for name in ITEMS:
            d = dev / "triplets" / name
            gt = score.load_rgb(d / "frame2.png")
            g_gt16 = vgg16(nets.resize_longer(nets.rgb_u8_to_unit(gt)))
            g_gt32 = vgg32(nets.resize_longer(nets.rgb_u8_to_unit(gt)))
            t_gt = alex(nets.rgb_u8_to_lpips(gt))
            res = nets.resize_longer(nets.rgb_u8_to_unit(gt))[0]
            for other in ["frame1", "frame3"]:
                pr = score.load_rgb(d / f"{other}.png")
                up = nets.rgb_u8_to_unit(pr)
                r = {"item": name, "truth": "frame2.png", "pred": f"{other}.png",
                     "w": int(gt.shape[1]), "h": int(gt.shape[0]),
                     "psnr": float(score.psnr(gt, pr)), "ssim": float(score.ssim(gt, pr)),
                     "ssim_y": float(structural_similarity(luma(gt), luma(pr), data_range=255, gaussian_weights=True,
                                                           sigma=1.5, use_sample_covariance=False)),
                     "sharpness": float(score.sharpness_ratio(gt, pr)),
                     "lpips_alex": float(lp(gt, pr)),
                     "lpips_export": nets.lpips_from_taps(t_gt, alex(nets.rgb_u8_to_lpips(pr))),
                     "style_export": nets.style_distance(g_gt16, vgg16(nets.resize_longer(up))),
                     "style_fp32": nets.style_distance(g_gt32, vgg32(nets.resize_longer(up))),
                     "truth_resized_hw": [int(res.shape[1]), int(res.shape[2])],
                     "truth_resized_mean": [float(res[c].double().mean()) for c in range(3)]}
                pairs.append(r)
                print(f"{name} {other}: psnr {r['psnr']:.4f} ssim {r['ssim']:.5f} lpips {r['lpips_alex']:.5f} "
                      f"(export {r['lpips_export']:.5f}) style {r['style_export']:.5g} (fp32 {r['style_fp32']:.5g})",
                      flush=True)
    out = {"generated_by": "tests/reference/make_metric_refs.py",
           "date": datetime.datetime.now().strftime("%Y-%m-%d %H:%M"),
           "versions": {"torch": torch.__version__, "numpy": np.__version__,
                        "skimage": __import__("skimage").__version__},
           "pairs": pairs}
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.out} ({len(pairs)} pairs)")


if __name__ == "__main__":
    main()
