"""The denoiser for inference, one timestep and style at a time, with the conditioning folded into its weights.

For a fixed timestep t and style, each block's adaLN numbers (shift, scale, gate) are constant
vectors, so the modulated input of a linear layer and a gated residual both fold into that
layer's weights:

    (LN(h)·(1 + scale) + shift) Wᵀ + b  =  LN(h) (W·diag(1 + scale))ᵀ + (W·shift + b)
    gate · (y Wᵀ + b)                   =  y (diag(gate)·W)ᵀ + gate·b

and the 1x1 channel mixes with their residuals fold into the projections beside them:
(x + x Mᵀ) Pᵀ = x (P (I + M))ᵀ, and likewise at the output. The result is the same network with
fewer passes over the activations. On a CPU this small model spends more time in those
elementwise passes than in its matrix products, so an SDS call runs faster: see bench_prior part b.

Rows arrive grouped: the SDS loss stacks its timesteps one after another, classifier-free
guidance stacks the conditional and the unconditional half, and a sampler uses one timestep a
step. Each run of equal (timestep, style) gets its own folded weights, made once and cached per
weight version: changing a weight in place makes a new fold. Inputs with many runs (a random
timestep per row) go to the plain network, as does anything that needs gradients.
"""
from __future__ import annotations

import threading
import weakref
from collections import OrderedDict

import torch
import torch.nn.functional as F

from core.diffusion.denoiser import Denoiser, sinusoidal

MAX_RUNS = 8  # more (timestep, style) runs than this in one call: the plain network is cheaper
CACHE = 16  # folds kept per denoiser (a sampler's 50 timesteps refold: each costs well under 1 ms)


def _autocast_dtype() -> torch.dtype | None:
    try:
        if torch.is_autocast_enabled("cpu"):
            return torch.get_autocast_dtype("cpu")
    except TypeError:  # an older torch: no device argument
        if torch.is_autocast_cpu_enabled():
            return torch.get_autocast_cpu_dtype()
    return None


class FoldedDenoiser:
    """Call it as the denoiser: ``folded(x_t, t, style) -> ε̂``, equal to ``net(x_t, t, style)`` up to rounding."""

    def __init__(self, net: Denoiser) -> None:
        self._net = weakref.ref(net)  # the registry below is keyed weakly by the network
        self._folds: OrderedDict[tuple, dict] = OrderedDict()
        self._lock = threading.Lock()  # the trainer's reward thread and a studio's stepper share a prior

    @property
    def net(self) -> Denoiser:
        net = self._net()
        if net is None:
            raise RuntimeError("the denoiser of this folded path no longer exists")
        return net

    def __call__(self, x_t: torch.Tensor, t: torch.Tensor, style: torch.Tensor | None = None) -> torch.Tensor:
        net = self.net
        if net.training or torch.is_grad_enabled():
            return net(x_t, t, style)
        B, W, C = x_t.shape
        if W != net.cfg.window or C != net.cfg.channels:
            return net(x_t, t, style)  # the network's own error message
        t = t.reshape(-1).expand(B) if t.numel() == 1 else t.reshape(-1)
        if net.style_emb is None:
            if style is not None and bool((style != 0).any()):
                return net(x_t, t, style)
            s = torch.zeros(B, dtype=torch.long, device=x_t.device)
        else:
            s = torch.full((B,), net.null_style, dtype=torch.long, device=x_t.device) if style is None \
                else style.reshape(-1).long()
        key = t.long() * (net.cfg.num_styles + 1) + s
        runs, counts = torch.unique_consecutive(key, return_counts=True)
        if len(runs) > MAX_RUNS:
            return net(x_t, t, style)
        version = tuple(p._version for p in net.parameters())
        dtype = _autocast_dtype()
        last = torch.cumsum(counts, 0) - 1  # each run's last row: its timestep and style
        out, at = [], 0
        for n, t_i, s_i in zip(counts.tolist(), t[last].tolist(), s[last].tolist()):
            out.append(self._forward(x_t[at:at + n], self._fold(int(t_i), int(s_i), version, dtype)))
            at += n
        return torch.cat(out) if len(out) > 1 else out[0]

    # --- internals ------------------------------------------------------------------------
    def _fold(self, t: int, style: int, version: tuple, dtype: torch.dtype | None) -> dict:
        key = (t, style, version, dtype)
        with self._lock:
            if key in self._folds:
                self._folds.move_to_end(key)
                return self._folds[key]
        fold = self._make_fold(t, style, dtype)  # outside the lock: two threads may both fold, harmlessly
        with self._lock:
            self._folds[key] = fold
            while len(self._folds) > CACHE:
                self._folds.popitem(last=False)
        return fold

    @torch.no_grad()
    def _make_fold(self, t: int, style: int, dtype: torch.dtype | None) -> dict:
        net = self.net
        D, C = net.cfg.width, net.cfg.channels
        emb = net.time_mlp(sinusoidal(torch.tensor([t]), net.cfg.time_channels))
        if net.style_emb is not None:
            emb = emb + net.style_emb(torch.tensor([style]))
        mod = net.adaln(emb).view(6, D)
        eye = torch.eye(C)
        fold = {"proj_in": net.proj_in.weight @ (eye + net.mix_in.weight[:, :, 0]),
                "proj_out": (eye + net.mix_out.weight[:, :, 0]) @ net.proj_out.weight,
                "pos": net.pos[:net.cfg.window], "blocks": []}
        for blk in net.blocks:
            shift_a, scale_a, gate_a, shift_m, scale_m, gate_m = (blk.scale_shift_table + mod).unbind(0)
            wqkv = blk.attn.qkv.weight
            win, bin_ = blk.mlp.proj_in.weight, blk.mlp.proj_in.bias
            fold["blocks"].append({
                "qkv_w": wqkv * (1 + scale_a)[None], "qkv_b": wqkv @ shift_a,
                "out_w": gate_a[:, None] * blk.attn.out.weight, "out_b": gate_a * blk.attn.out.bias,
                "in_w": win * (1 + scale_m)[None], "in_b": win @ shift_m + bin_,
                "mo_w": gate_m[:, None] * blk.mlp.proj_out.weight, "mo_b": gate_m * blk.mlp.proj_out.bias,
                "heads": blk.attn.heads})
        if dtype == torch.bfloat16:  # attention by hand (see _forward), its 1/sqrt(head size) in the query rows
            for b in fold["blocks"]:
                scale = torch.ones(3 * D)
                scale[:D] = (D // b["heads"]) ** -0.5
                b["qkv_w"], b["qkv_b"] = b["qkv_w"] * scale[:, None], b["qkv_b"] * scale
            fold["manual_attention"] = True
        if dtype is not None:  # cast once here, not in every linear call under autocast
            fold = {k: v.to(dtype) if isinstance(v, torch.Tensor) and k != "pos" else v for k, v in fold.items()}
            fold["blocks"] = [{k: v.to(dtype) if isinstance(v, torch.Tensor) else v for k, v in b.items()}
                              for b in fold["blocks"]]
        return fold

    @staticmethod
    def _forward(x: torch.Tensor, fold: dict) -> torch.Tensor:
        B, W, _ = x.shape
        h = F.linear(x, fold["proj_in"]) + fold["pos"][:W]  # fp32 positions: the residual stream stays fp32
        D = h.shape[-1]
        for b in fold["blocks"]:
            a = F.layer_norm(h, (D,), eps=1e-5)
            H = b["heads"]
            q, k, v = F.linear(a, b["qkv_w"], b["qkv_b"]).view(B, W, 3, H, D // H).permute(2, 0, 3, 1, 4)
            if fold.get("manual_attention"):
                # softmax(q kᵀ) v in plain ops, the query scaled in the fold: for 10-frame windows in bf16
                # the SDS losses ran 6-12 % faster than with scaled_dot_product_attention, whose CPU kernel
                # is made for long sequences (in fp32 it stays: there the plain ops were slower)
                y = (torch.softmax(q @ k.transpose(-1, -2), dim=-1) @ v).transpose(1, 2).reshape(B, W, D)
            else:
                y = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(B, W, D)
            h = h + F.linear(y, b["out_w"], b["out_b"])
            a = F.layer_norm(h, (D,), eps=1e-5)
            u, g = F.linear(a, b["in_w"], b["in_b"]).chunk(2, dim=-1)
            h = h + F.linear(u * F.silu(g), b["mo_w"], b["mo_b"])
        return F.linear(h, fold["proj_out"])


_FOLDED: "weakref.WeakKeyDictionary[Denoiser, FoldedDenoiser]" = weakref.WeakKeyDictionary()


def folded(net):
    """The folded inference path of ``net`` (one per denoiser, so its folds are shared); anything
    that is not a plain ``Denoiser`` (a compiled one, say) is returned as it is."""
    if type(net) is not Denoiser:
        return net
    f = _FOLDED.get(net)
    if f is None:
        f = _FOLDED[net] = FoldedDenoiser(net)
    return f
