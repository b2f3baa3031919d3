"""SMP reward throughput: the optimized path against the naive one, in the same run.

naive     : three separate fp32 eager forwards (one per ensemble timestep), normalizing on the way
stacked   : the three timesteps stacked into one batch (SMPReward's default path)
stacked + bf16 autocast : the same under bfloat16 autocast (AMX / AVX512-BF16 CPUs)
Both paths see the same noise, so their rewards must agree (max |dr| printed; goal < 1e-3).
Also: resident memory over many calls (goal: flat).
Run: python -m bench.bench_reward [--batch 4096] [--calls 10000]
"""
from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np
import torch

from bench.report import record, table
from core.character.humanoid import humanoid
from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.prior import Prior
from core.diffusion.schedule import NoiseSchedule
from core.diffusion.sds import sds_losses
from core.motion.features import FeatureNormalizer, feature_layout
from core.prior.reward import PAPER_TIMESTEPS, SMPReward


def make_prior(width: int, layers: int) -> Prior:
    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=width, layers=layers)).eval()
    rng = np.random.default_rng(0)
    return Prior(denoiser=net, normalizer=FeatureNormalizer(rng.normal(size=114), np.full(114, 0.7)),
                 layout=feature_layout(humanoid()), schedule=NoiseSchedule(50))


@torch.no_grad()
def naive_losses(prior: Prior, windows: np.ndarray, noise: torch.Tensor) -> np.ndarray:
    """Three separate fp32 forwards, one per timestep."""
    out = []
    for k, t in enumerate(PAPER_TIMESTEPS):
        x0 = prior.normalize(torch.as_tensor(windows, dtype=torch.float32))
        tt = torch.full((len(x0),), t, dtype=torch.long)
        x_t = prior.schedule.q_sample(x0, tt, noise[k])
        eps_hat = prior.denoiser(x_t, tt, None)
        out.append((eps_hat - noise[k]).pow(2).mean(dim=(1, 2)))
    return torch.stack(out, dim=1).numpy()


def rewards_from(losses: np.ndarray, mu: np.ndarray, w: float = 6.0) -> np.ndarray:
    return np.exp(-w * (losses / mu).mean(axis=1))


def bench_size(width: int, layers: int, batch: int, compile_too: bool = False) -> list[list[str]]:
    prior = make_prior(width, layers)
    x = np.random.default_rng(1).normal(size=(batch, 10, 114))
    noise = torch.randn((3, batch, 10, 114), generator=torch.Generator().manual_seed(2))
    naive_losses(prior, x[:256], noise[:, :256])  # warm up every path before timing it
    sds_losses(prior, prior.normalize(torch.as_tensor(x[:256], dtype=torch.float32)), PAPER_TIMESTEPS,
               noise=noise[:, :256])
    def best(fn, repeat: int = 3):
        """(result, best seconds of ``repeat`` calls): one call is too noisy on a shared box."""
        out, t_best = None, float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = fn()
            t_best = min(t_best, time.perf_counter() - t0)
        return out, t_best

    L_naive, t_naive = best(lambda: naive_losses(prior, x, noise))
    xn = prior.normalize(torch.as_tensor(x, dtype=torch.float32))
    L_stack, t_stack = best(lambda: sds_losses(prior, xn, PAPER_TIMESTEPS, noise=noise).numpy())
    sds_losses(prior, xn[:256], PAPER_TIMESTEPS, bf16=True, noise=noise[:, :256])  # warm up the bf16 kernels
    L_bf16, t_bf16 = best(lambda: sds_losses(prior, xn, PAPER_TIMESTEPS, bf16=True, noise=noise).numpy())
    # The trainer's setting (reward_chunk = 256): 256 windows x 3 timesteps per denoiser call stay in cache.
    L_c32, t_c32 = best(lambda: sds_losses(prior, xn, PAPER_TIMESTEPS, noise=noise, chunk=256).numpy())
    L_c16, t_c16 = best(lambda: sds_losses(prior, xn, PAPER_TIMESTEPS, bf16=True, noise=noise, chunk=256).numpy())
    # Normalize as the running mean would, and scale so rewards spread over (0, 1) rather
    # than sitting near e^-6: the comparison must be sensitive to loss differences.
    mu = L_naive.mean(axis=0) * 6.0
    r_naive = rewards_from(L_naive, mu)
    paths = [("naive: 3 fp32 forwards", L_naive, t_naive), ("stacked fp32", L_stack, t_stack),
             ("stacked bf16 autocast", L_bf16, t_bf16), ("stacked fp32, 256-window chunks", L_c32, t_c32),
             ("stacked bf16, 256-window chunks (trainer default)", L_c16, t_c16)]
    if compile_too:
        from core.diffusion.prior import compiled

        cp = compiled(prior)
        sds_losses(cp, xn, PAPER_TIMESTEPS, bf16=True, noise=noise)  # compiles (slow, once)
        t0 = time.perf_counter()
        L_comp = sds_losses(cp, xn, PAPER_TIMESTEPS, bf16=True, noise=noise).numpy()
        paths.append(("stacked bf16 + torch.compile", L_comp, time.perf_counter() - t0))
    rows = []
    for name, L, t in paths:
        dr = np.abs(rewards_from(L, mu) - r_naive).max()
        dl = (np.abs(L - L_naive) / L_naive).max()
        rows.append([f"{width}x{layers}", name, f"{batch / t:,.0f}", f"{t_naive / t:.2f}x", f"{dl:.1e}", f"{dr:.1e}"])
    return rows


def memory_soak(calls: int, batch: int) -> tuple[float, float]:
    prior = make_prior(128, 1)
    rew = SMPReward(prior, seed=0)
    x = np.random.default_rng(3).normal(size=(batch, 10, 114))
    for _ in range(50):
        rew(x)
    start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for _ in range(calls):
        rew(x)
    return start, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--calls", type=int, default=10000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--compile", action="store_true", help="also time a torch.compile'd denoiser (slow first call)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    rows = bench_size(256, 2, a.batch, a.compile) + bench_size(128, 1, a.batch, a.compile)
    m0, m1 = memory_soak(a.calls, 64)
    body = table(rows, ["denoiser (width x layers)", "path", "windows/s", "speed-up vs naive", "max rel. loss diff",
                        "max |reward diff| (r ~ 0.37 on average)"])
    body += (f"\n\nMemory over {a.calls:,} reward calls (batch 64, 128x1 prior): peak RSS {m0:.0f} MB after "
             f"warm-up, {m1:.0f} MB at the end ({m1 - m0:+.1f} MB).")
    record("reward", "SMP reward: ensemble SDS throughput and memory",
           body, f"python -m bench.bench_reward --batch {a.batch} --calls {a.calls}" + (" --compile" if a.compile else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
