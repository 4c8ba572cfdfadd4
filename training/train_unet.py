"""Trains the generator v2 / v3 (training/unet.py) on the samples of `brushflow dataset --prior`.

    python training/train_unet.py --config training/configs/unet-v3.yaml [--smoke] [--steps N]

`in_channels` in the config: 24 (v2) or 29 (v3: the stroke targets as inputs); `init_from` a
checkpoint with fewer input channels (v3 from v2's best.pt) widens the stem with zero weights,
so step 0 computes v2's output (`val_at_start: true` logs that validation, step 0).

Resumable: CKPT_DIR/last.pt (model, optimizer, step, RNG) every `ckpt_every` steps, loaded on
start when present (else `init_from`, a committed checkpoint: weights only). Loss log
CKPT_DIR/log.jsonl (one JSON line per `log_every` steps; validation lines carry `val_l1`,
`val_psnr` of the network and `val_l1_prior` / `val_psnr_prior`, `val_psnr_composite` of its two
inputs, on the validation split, which is what checkpoints are chosen on: `best.pt` is the step
with the highest val_psnr, or with `select: lpips` the lowest val_lpips, LPIPS-alex of the 8-bit
output, logged with the prior's and the composite's).

Losses (paper eq. 13-20; Table 1 weights in the config): rec = mean |I_t - I_gt|; style = the
VGG-16 Gram loss of losses.StyleLoss against (1 - t) G(I0) + t G(I1) of the same crop; temp =
eq. 19 on samples with a second in-between; perc = losses.PerceptualLoss (VGG-16 feature L1
against the truth, relative per layer; v4); geo = eq. 13 against the interpolated stroke targets'
E_target (input channel 24; `geo_truth_edges: true` takes the truth's own Canny edges, targets
channel 0, instead: only for ablation); remap = eq. 20 against E_target, D* and the weight
(losses.l_remap_targets; needs the v3 channels). LPIPS is how the product is judged, so it is
not a loss.
"""
import argparse
import json
import math
import os
import random
import subprocess
import time

import numpy as np
import torch
import yaml

import data_unet as data
import losses
import unet

import nets  # models/export (on the path through losses)


def psnr(a, b):
    mse = ((a - b) ** 2).mean().item()
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def batch_losses(net, style, b, weights, use_style, geo_truth=False, perc=None):
    x = b["x"]
    y = net(x)
    pred = unet.compose(x, y)
    terms = {"rec": losses.l_rec(pred, b["gt"])}
    if weights.get("perc", 0) > 0:
        terms["perc"] = perc(pred, b["gt"])
    v3 = x.shape[1] >= unet.IN_CHANNELS_V3
    if weights.get("geo", 0) > 0:
        if geo_truth or not v3:
            terms["geo"] = losses.l_geo(pred, b["targets"][:, 0])
        else:
            terms["geo"] = losses.l_geo(pred, x[:, 24])
    if weights.get("remap", 0) > 0:
        if not v3:
            raise SystemExit("remap needs the stroke targets as inputs (in_channels: 29)")
        occ = torch.maximum(x[:, 16], x[:, 17])
        terms["remap"] = losses.l_remap_targets(pred, x[:, 24], x[:, 25:27], x[:, 28], x[:, 18], occ)
    if weights.get("style", 0) > 0 and use_style:
        style.cache = {}
        vmag = x[:, 19] * 32.0
        terms["style"] = style(pred, [f"{n}#{i}" for i, n in enumerate(b["names"])], b["keys"], b["t"], vmag)
    idx = [i for i, bx in enumerate(b["bx"]) if bx is not None]
    if weights.get("temp", 0) > 0 and idx:
        xb = torch.stack([b["bx"][i] for i in idx])
        pred_b = unet.compose(xb, net(xb))
        # M_static: where the carried flow moves < 1 px at both times
        m_static = (1 - torch.maximum(x[idx, 19], xb[:, 19]) * 32.0).clamp(0, 1)
        # w_style = 1 - H / max H (eq. 19: intentional texture flicker is penalised less)
        ent = b["ent"][idx]
        w_style = 1 - ent / ent.flatten(1).max(1)[0].clamp(min=1e-6).view(-1, 1, 1)
        terms["temp"] = losses.l_temp(pred[idx], pred_b, m_static, w_style) * len(idx) / x.shape[0]
    total = sum(weights.get(k, 0) * v for k, v in terms.items())
    return total, terms


def evaluate(net, cache, limit=None, lpips_net=None):
    """Validation means; with `lpips_net` (nets.LpipsAlexTaps) also LPIPS-alex of the network, the
    prior and the composite: for choosing checkpoints on the pool's validation split only (never
    a loss, never dev)."""
    net.eval()
    acc = {"l1": 0.0, "psnr": 0.0, "l1_prior": 0.0, "psnr_prior": 0.0, "psnr_composite": 0.0}
    if lpips_net is not None:
        acc.update({"lpips": 0.0, "lpips_prior": 0.0, "lpips_composite": 0.0})
    n = len(cache) if limit is None else min(limit, len(cache))
    with torch.no_grad():
        for i in range(n):
            s = cache.get(i)
            x = s["x"].float()[None]
            gt = s["gt"].float()[None]
            h, w = x.shape[-2:]
            y = net(unet.pad_input(x))[..., :h, :w]
            pred = unet.compose(x, y)
            b = unet.prior_image(x).clamp(0, 1)
            acc["l1"] += (pred - gt).abs().mean().item()
            acc["psnr"] += psnr(pred, gt)
            acc["l1_prior"] += (b - gt).abs().mean().item()
            acc["psnr_prior"] += psnr(b, gt)
            acc["psnr_composite"] += psnr(x[:, 13:16].clamp(0, 1), gt)
            if lpips_net is not None:
                tg = lpips_net(gt * 2 - 1)
                for k, img in (("lpips", pred), ("lpips_prior", b), ("lpips_composite", x[:, 13:16])):
                    q = (img.clamp(0, 1) * 255).round() / 255  # the 8-bit frame the product writes
                    acc[k] += nets.lpips_from_taps(lpips_net(q * 2 - 1), tg)
    net.train()
    return {k: v / max(n, 1) for k, v in acc.items()}


def binary_hash(bin_path):
    """The inputs hash of the brushflow binary (`brushflow dataset --print-inputs-hash`)."""
    try:
        out = subprocess.run([bin_path, "dataset", "--print-inputs-hash"], capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True)
    ap.add_argument("--smoke", action="store_true", help="a few steps on a few samples, no resume")
    ap.add_argument("--steps", type=int, help="override the config's step budget")
    ap.add_argument("--brushflow", default=os.environ.get("BRUSHFLOW_BIN", ""),
                    help="the binary whose inputs hash the cache must carry (default: no check)")
    a = ap.parse_args()
    with open(a.config) as f:
        cfg = yaml.safe_load(f)
    torch.set_num_threads(int(cfg.get("threads", 2)))
    seed = int(cfg.get("seed", 1))
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    ckpt_dir = cfg["ckpt_dir"] + ("-smoke" if a.smoke else "")
    os.makedirs(ckpt_dir, exist_ok=True)
    steps = a.steps or int(cfg["steps"])
    batch, patch = int(cfg["batch"]), int(cfg.get("patch", 192))
    want = binary_hash(a.brushflow) if a.brushflow else None
    train_dirs = data.list_samples(cfg["train"], want)
    val_dirs = data.list_samples(cfg["val"], want)
    if a.smoke:
        steps, batch = 3, 2
        train_dirs, val_dirs = train_dirs[:4], val_dirs[:2]
        cfg["style_side"] = 64
    if not train_dirs:
        raise SystemExit(f"no samples under {cfg['train']} (run brushflow dataset --prior first)")
    in_ch = int(cfg.get("in_channels", unet.IN_CHANNELS))
    train, val = data.Cache(train_dirs, in_ch), data.Cache(val_dirs, in_ch)
    net = unet.UNet(tuple(cfg.get("widths", unet.WIDTHS)), in_channels=in_ch)
    opt = torch.optim.Adam(net.parameters(), lr=float(cfg["lr"]))
    weights = cfg["weights"]
    style = losses.StyleLoss(int(cfg.get("style_side", 128))) if weights.get("style", 0) > 0 else None
    perc = losses.PerceptualLoss() if weights.get("perc", 0) > 0 else None
    # checkpoint choice on the validation split: highest PSNR (default) or lowest LPIPS-alex
    select = cfg.get("select", "psnr")
    if select not in ("psnr", "lpips"):
        raise SystemExit(f"select: {select!r} is neither psnr nor lpips")
    lpips_net = nets.LpipsAlexTaps() if select == "lpips" else None

    def score(v):
        return v["psnr"] if select == "psnr" else -v["lpips"]
    step, best = 0, -1e9
    last = os.path.join(ckpt_dir, "last.pt")
    init = cfg.get("init_from")
    if os.path.isfile(last) and not a.smoke:
        ck = torch.load(last, weights_only=False)
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        step, best = ck["step"], ck.get("best", -1e9)
        random.setstate(ck["py_rng"])
        torch.set_rng_state(ck["torch_rng"])
        print(f"resumed at step {step} from {last}")
    elif init and os.path.isfile(init) and not a.smoke:
        ck = torch.load(init, weights_only=False)
        net.load_state_dict(unet.widen_input(ck["model"] if "model" in ck else ck, in_ch))
        if cfg.get("reset_gate"):
            with torch.no_grad():
                net.head.bias[0] = unet.GATE_BIAS0
        step = int(ck.get("step", 0)) if cfg.get("keep_step", True) else 0
        print(f"initialised from {init} (step {step})")
    log = open(os.path.join(ckpt_dir, "log.jsonl"), "a")
    lr0, lr1 = float(cfg["lr"]), float(cfg.get("lr_final", cfg["lr"]))
    warm = int(cfg.get("warmup", 0))
    t0 = time.time()
    rng = random.Random(seed + step)
    print(f"{len(train)} train / {len(val)} val samples, {unet.count_params(net)} params, patch {patch}, "
          f"batch {batch}", flush=True)

    def save(path=last):
        tmp = path + ".tmp"
        torch.save({"model": net.state_dict(), "opt": opt.state_dict(), "step": step, "best": best,
                    "py_rng": random.getstate(), "torch_rng": torch.get_rng_state(), "config": cfg}, tmp)
        os.replace(tmp, path)

    every = int(cfg.get("style_every", 1))
    geo_truth = bool(cfg.get("geo_truth_edges", False))
    if cfg.get("val_at_start") and step == 0 and val and not a.smoke:
        v = evaluate(net, val, lpips_net=lpips_net)
        rec = {"step": 0, **{f"val_{k}": round(x, 5) for k, x in v.items()}}
        best = score(v)
        save(os.path.join(ckpt_dir, "best.pt"))
        rec["best"] = True
        log.write(json.dumps(rec) + "\n")
        log.flush()
        print(json.dumps(rec), flush=True)
    while step < steps:
        frac = step / max(steps - 1, 1)
        lr = lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * frac))
        if step < warm:
            lr *= (step + 1) / warm
        for g in opt.param_groups:
            g["lr"] = lr
        idx = random.sample(range(len(train)), min(batch, len(train)))
        b = data.crop_batch([train.get(i) for i in idx], patch, rng)
        w = dict(weights)
        if "style" in w:
            w["style"] = w["style"] * every
        total, terms = batch_losses(net, style, b, w, use_style=(step % every == 0), geo_truth=geo_truth, perc=perc)
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        step += 1
        if step % int(cfg.get("log_every", 10)) == 0 or a.smoke:
            rec = {"step": step, "sec": round(time.time() - t0, 1), "lr": lr, "total": total.item()}
            rec.update({k: v.item() for k, v in terms.items()})
            log.write(json.dumps(rec) + "\n")
            log.flush()
            print(json.dumps(rec), flush=True)
        if step % int(cfg.get("ckpt_every", 50)) == 0 or step == steps:
            save()
        if step % int(cfg.get("relist_every", 250)) == 0 and not a.smoke:
            # samples that `brushflow dataset` finished since the start join the training set
            new = [d for d in data.list_samples(cfg["train"], want) if d not in set(train.dirs)]
            if new:
                train.dirs.extend(new)
                print(f"{len(new)} new training samples ({len(train)} in all)", flush=True)
            newv = [d for d in data.list_samples(cfg["val"], want) if d not in set(val.dirs)]
            if newv:
                val.dirs.extend(newv)
                best = -1e9  # a larger validation set: best is re-established on it
        if val and (step % int(cfg.get("val_every", 200)) == 0 or step == steps):
            v = evaluate(net, val, lpips_net=lpips_net)
            rec = {"step": step, **{f"val_{k}": round(x, 5) for k, x in v.items()}}
            if score(v) > best:
                best = score(v)
                save(os.path.join(ckpt_dir, "best.pt"))
                rec["best"] = True
            save()
            log.write(json.dumps(rec) + "\n")
            log.flush()
            print(json.dumps(rec), flush=True)
    save()


if __name__ == "__main__":
    main()
