"""Throughput of the denoiser on this machine: training steps/s and SDS windows/s.

    python -m core.diffusion.bench [--threads 2] [--width 256 --layers 2] [--bf16]
"""
from __future__ import annotations

import argparse
import time

import torch

from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.prior import Prior
from core.diffusion.schedule import NoiseSchedule
from core.diffusion.sds import sds_losses


def bench(width: int, layers: int, batch: int = 512, sds_batch: int = 4096, steps: int = 5,
          bf16: bool = False) -> dict:
    net = Denoiser(DenoiserConfig(width=width, layers=layers))
    sched = NoiseSchedule()
    opt = torch.optim.AdamW(net.parameters(), lr=2e-4)
    x = torch.randn(batch, 10, 114)

    def train_step():
        t = torch.randint(0, 50, (batch,))
        eps = torch.randn_like(x)
        loss = (net(sched.q_sample(x, t, eps), t) - eps).abs().mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()

    train_step()
    t0 = time.perf_counter()
    for _ in range(steps):
        train_step()
    train_sps = steps / (time.perf_counter() - t0)
    net.eval()
    prior = Prior(net, None, None, sched)  # normalizer/layout unused by sds_losses
    xs = torch.randn(sds_batch, 10, 114)
    sds_losses(prior, xs[:256], bf16=bf16)
    t0 = time.perf_counter()
    reps = 2
    for _ in range(reps):
        sds_losses(prior, xs, bf16=bf16)
    wps = reps * sds_batch / (time.perf_counter() - t0)
    return {"width": width, "layers": layers, "params": net.num_parameters(), "train_steps_per_s@%d" % batch: round(train_sps, 2),
            "sds_windows_per_s@%dx3" % sds_batch: round(wps, 1), "bf16": bf16, "threads": torch.get_num_threads()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--width", type=int, nargs="*", default=[256, 128, 64])
    ap.add_argument("--layers", type=int, nargs="*", default=[2, 1, 2])
    ap.add_argument("--bf16", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    for w, L in zip(a.width, a.layers):
        print(bench(w, L, bf16=a.bf16), flush=True)


if __name__ == "__main__":
    main()
