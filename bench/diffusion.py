"""Diffusion-denoiser benchmark: prints one JSON object.

    python bench/diffusion.py [--anchors 25] [--channels 4] [--width 128] [--layers 4] [--repeat 3]

* parameters of the default network;
* forward latency at batch 1 (one 10-frame window);
* one AdamW train step at batch 32, with 1 and 2 torch threads (the machine is shared: the
  better one is the one to use);
* GeneOH-style denoising of one window: DDPM from t0 = 200 (201 network calls) and DDIM with
  10 and 20 steps, and DDIM 10 steps averaged over 4 seeds (folded into the batch).
Times are the best of ``--repeat`` runs, in seconds; the network is untrained (timings only).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch

from gshoi.diffusion import DenoiserNet, GaussianDiffusion, ModelConfig
from gshoi.versions import with_versions


def _best(fn, repeat: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anchors", type=int, default=25)
    ap.add_argument("--channels", type=int, default=4)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--t0", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="threads for the latency numbers")
    args = ap.parse_args()
    cfg = ModelConfig(anchors=args.anchors, channels=args.channels, width=args.width, layers=args.layers)
    torch.manual_seed(0)
    model = DenoiserNet(cfg)
    diff = GaussianDiffusion()
    g = torch.Generator().manual_seed(0)
    x1 = torch.randn(1, cfg.frames, 21, cfg.anchors, cfg.channels, generator=g)
    xb = torch.randn(32, cfg.frames, 21, cfg.anchors, cfg.channels, generator=g)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def train_step():
        loss = diff.loss(model, xb, g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    res: dict = {
        "config": cfg.to_dict(),
        "parameters": model.num_parameters(),
        "cpu": platform.processor() or platform.machine(),
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    model.train()
    for th in (1, 2):
        torch.set_num_threads(th)
        res[f"train_step_b32_threads{th}_s"] = round(_best(train_step, args.repeat), 4)
    torch.set_num_threads(args.threads)
    res["latency_threads"] = args.threads
    model.eval()
    t1 = torch.tensor([100])
    with torch.no_grad():
        res["forward_b1_s"] = round(_best(lambda: model(x1, t1), args.repeat * 5), 5)

    def den(sampler, steps, seeds=1):
        return lambda: diff.denoise(model, x1, t0=args.t0, sampler=sampler, steps=steps, seeds=seeds,
                                    generator=torch.Generator().manual_seed(1))  # fmt: skip

    res["t0"] = args.t0
    res["ddpm_from_t0_total_s"] = round(_best(den("ddpm", 0), 1), 4)
    res["ddpm_per_step_s"] = round(res["ddpm_from_t0_total_s"] / (args.t0 + 1), 5)
    res["ddim10_total_s"] = round(_best(den("ddim", 10), args.repeat), 4)
    res["ddim20_total_s"] = round(_best(den("ddim", 20), args.repeat), 4)
    res["ddim10_seeds4_total_s"] = round(_best(den("ddim", 10, 4), args.repeat), 4)
    print(json.dumps(with_versions(res), indent=1))


if __name__ == "__main__":
    main()
