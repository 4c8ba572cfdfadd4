"""Trains the refinement network with the paper's losses (eq. 13-22).

    python training/train.py --config training/configs/refine-v1.yaml [--smoke] [--steps N]

Resumable: the checkpoint CKPT_DIR/last.pt (model, optimizer, step, RNG) is written every
`ckpt_every` steps and loaded on start when present. The loss log is CKPT_DIR/log.jsonl (one
JSON line per `log_every` steps: step, seconds, each loss term, total; validation lines carry
`val_l1` of the network and `val_l1_composite` of the composite it refines).
"""
import argparse
import json
import math
import os
import random
import time

import numpy as np
import torch
import yaml

import bfnet
import data
import losses


def batch_losses(net, style, batch_samples, weights, use_style=True):
    b = data.collate(batch_samples)
    y = net(b["x"])
    ns = batch_samples[0]["net_size"]
    pred = bfnet.compose(y, b["cand"], b["guide"], ns)
    terms = {"rec": losses.l_rec(pred, b["gt"])}
    if weights.get("geo", 0) > 0:
        terms["geo"] = losses.l_geo(pred, b["targets"][:, 0])
    if weights.get("style", 0) > 0 and use_style:
        keys = torch.stack([s["keys"] for s in batch_samples])
        t = [s["t"] for s in batch_samples]
        terms["style"] = style(pred, [s["name"] for s in batch_samples], keys, t, b["masks"][:, 3])
    if weights.get("remap", 0) > 0:
        tg = b["targets"]
        d_star = losses.direction_vec_of_angle(tg[:, 1], tg[:, 2])
        occ = torch.maximum(b["masks"][:, 0], b["masks"][:, 1])
        terms["remap"] = losses.l_remap(pred, d_star, tg[:, 3], b["masks"][:, 2], occ)
    # L_temp only where something is static in both outputs (moves < 1 px): on most camera
    # samples M_static is 0 everywhere and the second forward pass would be wasted.
    def static(s):
        return (1 - torch.maximum(s["masks"][3], s["b"]["masks"][3])).clamp(0, 1)

    idx = [i for i, s in enumerate(batch_samples)
           if s["b"] is not None and static(s).sum().item() > 0]
    with_b = [batch_samples[i] for i in idx]
    if weights.get("temp", 0) > 0 and with_b:
        bb = data.collate(with_b, "b")
        pred_b = bfnet.compose(net(bb["x"]), bb["cand"], bb["guide"], ns)
        m_static = torch.stack([static(s) for s in with_b])
        ent = torch.stack([s["keyfields"][:, 2] for s in with_b]).amin(1)
        w_style = 1 - ent / ent.flatten(1).max(1)[0].clamp(min=1e-6).view(-1, 1, 1)
        # averaged over the whole batch, as the other terms
        terms["temp"] = losses.l_temp(pred[idx], pred_b, m_static, w_style) * len(idx) / len(batch_samples)
    total = sum(weights.get(k, 0) * v for k, v in terms.items())
    return total, terms, pred, b


def evaluate(net, cache, limit=None):
    net.eval()
    l1, l1c, n = 0.0, 0.0, 0
    with torch.no_grad():
        for i in range(len(cache) if limit is None else min(limit, len(cache))):
            s = cache.get(i)
            b = data.collate([s])
            pred = bfnet.compose(net(b["x"]), b["cand"], b["guide"], s["net_size"])
            l1 += (pred - b["gt"]).abs().mean().item()
            l1c += (b["cand"][:, 0] - b["gt"]).abs().mean().item()
            n += 1
    net.train()
    return l1 / max(n, 1), l1c / max(n, 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True)
    ap.add_argument("--smoke", action="store_true", help="a few steps on a few samples, no resume")
    ap.add_argument("--steps", type=int, help="override the config's step budget")
    a = ap.parse_args()
    with open(a.config) as f:
        cfg = yaml.safe_load(f)
    torch.set_num_threads(int(cfg.get("threads", 1)))
    seed = int(cfg.get("seed", 1))
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    ckpt_dir = cfg["ckpt_dir"] + ("-smoke" if a.smoke else "")
    os.makedirs(ckpt_dir, exist_ok=True)
    steps = a.steps or int(cfg["steps"])
    batch = int(cfg["batch"])
    train_dirs = data.list_samples(cfg["train"])
    val_dirs = data.list_samples(cfg["val"]) if os.path.isdir(cfg["val"]) else []
    if a.smoke:
        steps, batch = 3, 2
        train_dirs, val_dirs = train_dirs[:4], val_dirs[:2]
        cfg["style_side"] = 64
    if not train_dirs:
        raise SystemExit(f"no samples under {cfg['train']} (run brushflow dataset first)")
    train, val = data.Cache(train_dirs), data.Cache(val_dirs)
    net = bfnet.RefineNet(tuple(cfg.get("width", (24, 32, 48, 64))))
    opt = torch.optim.Adam(net.parameters(), lr=float(cfg["lr"]))
    weights = cfg["weights"]
    style = losses.StyleLoss(int(cfg.get("style_side", 128))) if weights.get("style", 0) > 0 else None
    step = 0
    last = os.path.join(ckpt_dir, "last.pt")
    init = cfg.get("init_from")
    src = last if os.path.isfile(last) else (init if init and os.path.isfile(init) else None)
    if src and not a.smoke:
        # Resume this run, or start a second stage from another run's checkpoint (init_from):
        # weights, optimizer state and step count carry over, the loss weights are this config's.
        ck = torch.load(src, weights_only=False)
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        step = ck["step"]
        random.setstate(ck["py_rng"])
        torch.set_rng_state(ck["torch_rng"])
        print(f"resumed at step {step} from {src}")
    log = open(os.path.join(ckpt_dir, "log.jsonl"), "a")
    lr0, lr1 = float(cfg["lr"]), float(cfg.get("lr_final", cfg["lr"]))
    t0 = time.time()
    print(f"{len(train)} train / {len(val)} val samples, {sum(p.numel() for p in net.parameters())} params")

    def save():
        tmp = last + ".tmp"
        torch.save({"model": net.state_dict(), "opt": opt.state_dict(), "step": step,
                    "py_rng": random.getstate(), "torch_rng": torch.get_rng_state(), "config": cfg}, tmp)
        os.replace(tmp, last)

    while step < steps:
        frac = step / max(steps - 1, 1)
        for g in opt.param_groups:
            g["lr"] = lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * frac))
        idx = random.sample(range(len(train)), min(batch, len(train)))
        samples = [train.get(i) for i in idx]
        # L_style (VGG-16, ~90% of a step's CPU time) every `style_every` steps, scaled up by
        # the same factor so its average weight stays the configured one.
        every = int(cfg.get("style_every", 1))
        w = dict(weights)
        if "style" in w:
            w["style"] = w["style"] * every
        total, terms, _, _ = batch_losses(net, style, samples, w, use_style=(step % every == 0))
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        step += 1
        if step % int(cfg.get("log_every", 10)) == 0 or a.smoke:
            rec = {"step": step, "sec": round(time.time() - t0, 1), "total": total.item()}
            rec.update({k: v.item() for k, v in terms.items()})
            log.write(json.dumps(rec) + "\n")
            log.flush()
            print(json.dumps(rec), flush=True)
        if step % int(cfg.get("ckpt_every", 50)) == 0 or step == steps:
            save()
        if val and (step % int(cfg.get("val_every", 200)) == 0 or step == steps):
            v, vc = evaluate(net, val)
            rec = {"step": step, "val_l1": v, "val_l1_composite": vc}
            log.write(json.dumps(rec) + "\n")
            log.flush()
            print(json.dumps(rec), flush=True)
    save()


if __name__ == "__main__":
    main()
