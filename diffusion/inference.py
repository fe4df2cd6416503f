"""The sampler's fast path: :class:`UNet1D` evaluated with its weights packed for matrix products.

One query shares its condition (one view, one problem) across all samples, and every sample of a DDIM step
has the same timestep, so each FiLM block's scale and shift are one vector per step: :meth:`PackedUNet.film`
computes them for all the query's steps in one matrix product, before the first step. The trajectories stay in
``(B, L, C)`` layout (the network's own input layout): a length-preserving convolution of kernel k is one
GEMM of the ``(B·L, k·C)`` windows (contiguous in that layout) against the ``(k·C, C_out)`` weight, the
stride-2 down-sampling and the transposed up-sampling convolutions likewise, GroupNorm is torch's on the
channels-last view, Mish is written in four passes. The result equals the module
path's to float rounding (``tests/test_diffusion_inference.py``); the arithmetic is ~0.5 GFLOP a step for
12 samples of the default model, and the GEMMs are about half the time (``docs/diffusion.md``).

Inference only: no autograd (call it under ``torch.inference_mode``), weights copied when packed — pack again
after the weights change (:func:`packed` does, by the parameters' version counters).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from diffusion.unet import FiLMResBlock, UNet1D, step_embedding


def mish(x: torch.Tensor) -> torch.Tensor:
    """``x · tanh(log(1 + e^x))`` in four passes (``F.mish`` costs ~2.5 times as much on one core); equal to
    float rounding, and ``x`` where ``e^x`` overflows."""
    return x.exp().log1p_().tanh_().mul_(x)


class _Conv:
    """A 1-D convolution of odd kernel ``k`` (same length) or the stride-2 ``k = 3`` down-sampling, as a GEMM over
    windows of ``(B, L, C)``."""

    def __init__(self, conv: torch.nn.Conv1d):
        if conv.groups != 1 or conv.dilation[0] != 1 or conv.padding_mode != "zeros" or conv.bias is None:
            raise ValueError("packed convolutions expect groups 1, dilation 1, zero padding and a bias")
        w = conv.weight.detach()  # (C_out, C_in, k)
        self.k, self.stride, self.pad = w.shape[2], conv.stride[0], conv.padding[0]
        self.c_in = w.shape[1]
        self.w = w.permute(2, 1, 0).reshape(self.k * self.c_in, w.shape[0]).contiguous()  # (k C_in, C_out)
        self.b = conv.bias.detach().clone()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        B, L, C = x.shape
        if self.k == 1:
            return torch.addmm(self.b, x.reshape(B * L, C), self.w).view(B, L, -1)
        cols = F.pad(x, (0, 0, self.pad, self.pad)).unfold(1, self.k, self.stride)  # (B, L_out, C, k) view
        lo = cols.shape[1]
        return torch.addmm(self.b, cols.transpose(2, 3).reshape(B * lo, self.k * C), self.w).view(B, lo, -1)


class _ConvT:
    """``ConvTranspose1d(C, C, 4, stride 2, padding 1)`` as one GEMM: output ``2m`` takes inputs ``m`` and ``m-1``
    (taps 1 and 3), output ``2m+1`` inputs ``m+1`` and ``m`` (taps 0 and 2)."""

    def __init__(self, conv: torch.nn.ConvTranspose1d):
        w = conv.weight.detach()  # (C_in, C_out, 4)
        if w.shape[2] != 4 or conv.stride[0] != 2 or conv.padding[0] != 1 or conv.groups != 1:
            raise ValueError("packed up-sampling expects ConvTranspose1d(C, C, 4, 2, 1)")
        c_in, c_out = w.shape[0], w.shape[1]
        z = torch.zeros(c_in, c_out, dtype=w.dtype, device=w.device)
        even = torch.cat([w[:, :, 3], w[:, :, 1], z])  # windows [x[m-1], x[m], x[m+1]]
        odd = torch.cat([z, w[:, :, 2], w[:, :, 0]])
        self.w = torch.cat([even, odd], dim=1).contiguous()  # (3 C_in, 2 C_out)
        self.b = conv.bias.detach().repeat(2)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        B, L, C = x.shape
        cols = F.pad(x, (0, 0, 1, 1)).unfold(1, 3, 1).transpose(2, 3).reshape(B * L, 3 * C)
        return torch.addmm(self.b, cols, self.w).view(B, 2 * L, -1)  # (B, L, [even, odd]) -> (B, 2L, C_out)


class _NormMish:
    """``Mish(GroupNorm(x))`` on contiguous ``(B, L, C)``: torch's GroupNorm reads it as a channels-last
    ``(B, C, L, 1)`` image, which its CPU kernel normalises in place of layout (no copy; on the transposed
    ``(B, C, L)`` view it copies first and costs ~1.6 times as much, a reduction over the interleaved groups
    of ``(B, L, C)`` ~5 times), and the result is contiguous ``(B, L, C)`` again."""

    def __init__(self, gn: torch.nn.GroupNorm):
        self.g, self.eps = gn.num_groups, gn.eps
        self.gamma, self.beta = gn.weight.detach().clone(), gn.bias.detach().clone()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        B, L, C = x.shape
        y = F.group_norm(x.view(B, L, 1, C).permute(0, 3, 1, 2), self.g, self.gamma, self.beta, self.eps)
        return mish(y.permute(0, 2, 3, 1).reshape(B, L, C))


class _Block:
    """A :class:`FiLMResBlock`; its FiLM linear is packed into :class:`PackedUNet`'s one condition product."""

    def __init__(self, r: FiLMResBlock):
        self.conv1, self.nm1 = _Conv(r.conv1[0]), _NormMish(r.conv1[1])
        self.conv2, self.nm2 = _Conv(r.conv2[0]), _NormMish(r.conv2[1])
        self.skip = _Conv(r.skip) if isinstance(r.skip, torch.nn.Conv1d) else None
        lin = r.film[1]
        self.film_w, self.film_b = lin.weight.detach(), lin.bias.detach()
        self.c = self.film_w.shape[0] // 2

    def __call__(self, x: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        h = torch.addcmul(shift, self.nm1(self.conv1(x)), scale)
        h = self.nm2(self.conv2(h))
        return h.add_(self.skip(x) if self.skip is not None else x)


class PackedUNet:
    """A :class:`UNet1D`'s weights packed for :meth:`film` (once per query) and :meth:`__call__` (each step)."""

    def __init__(self, unet: UNet1D):
        self.step_dim = unet.cfg.step_dim
        self.step = unet.step  # the step MLP runs once per query on a handful of rows: as the module
        self.down = [(_Block(r1), _Block(r2), _Conv(d) if isinstance(d, torch.nn.Conv1d) else None)
                     for r1, r2, d in unet.down]
        self.mid = [_Block(r) for r in unet.mid]
        self.up = [(_Block(r1), _Block(r2), _ConvT(u)) for r1, r2, u in unet.up]
        self.out_conv, self.out_nm = _Conv(unet.out[0][0]), _NormMish(unet.out[0][1])
        self.out_proj = _Conv(unet.out[1])
        self.factor = unet.factor
        blocks = self.blocks()
        # FiLM(g) = W mish(g) + b with g = [step features, cond]: split W so that the step part is computed once
        # per visiting order (cached) and the condition part once per query
        w = torch.cat([b.film_w for b in blocks])  # (sum 2 c, step_dim + cond_dim)
        self.film_w_step = w[:, :self.step_dim].t().contiguous()
        self.film_w_cond = w[:, self.step_dim:].t().contiguous()
        self.film_b = torch.cat([b.film_b for b in blocks])
        self.film_slices, at = [], 0
        for b in blocks:
            self.film_slices.append((at, b.c))
            at += 2 * b.c
        self._step_part: dict[tuple[int, ...], torch.Tensor] = {}

    def blocks(self) -> list[_Block]:
        return [b for r1, r2, _ in self.down for b in (r1, r2)] + self.mid + [b for r1, r2, _ in self.up
                                                                               for b in (r1, r2)]

    def film(self, t: list[int], cond: torch.Tensor) -> list[list[tuple[torch.Tensor, torch.Tensor]]]:
        """Steps ``t`` and one condition ``cond (1, cond_dim)`` -> per step, per block ``(scale, shift)``, each
        ``(C,)``: what ``FiLMResBlock.film`` gives every sample of that step."""
        key = tuple(t)
        if key not in self._step_part:
            tt = torch.tensor(key, dtype=torch.long, device=cond.device)
            feat = self.step(step_embedding(tt, self.step_dim))
            self._step_part[key] = torch.addmm(self.film_b, F.mish(feat), self.film_w_step)  # (S, sum 2 c)
        ss = self._step_part[key] + F.mish(cond) @ self.film_w_cond
        return [[(ss[s, a:a + c], ss[s, a + c:a + 2 * c]) for a, c in self.film_slices] for s in range(len(key))]

    def __call__(self, x: torch.Tensor, film: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """``x (B, T, 7)`` and one step's :meth:`film` -> the clean estimate ``(B, T, 7)``, as ``UNet1D.forward``."""
        if x.dim() != 3 or x.shape[1] % self.factor:
            raise ValueError(f"expected trajectories (B, T, 7) with T divisible by {self.factor}, "
                             f"got {tuple(x.shape)}")
        it = iter(film)
        h = x.contiguous()
        skips = []
        for r1, r2, down in self.down:
            h = r2(r1(h, *next(it)), *next(it))
            skips.append(h)
            if down is not None:
                h = down(h)
        for r in self.mid:
            h = r(h, *next(it))
        for r1, r2, up in self.up:
            h = r2(r1(torch.cat([h, skips.pop()], dim=2), *next(it)), *next(it))
            h = up(h)
        return self.out_proj(self.out_nm(self.out_conv(h)))


def _versions(module: torch.nn.Module) -> tuple:
    return tuple((id(p), p._version) for p in module.parameters())


def packed(unet: UNet1D) -> PackedUNet:
    """``unet``'s :class:`PackedUNet`, cached on the module and packed again when any parameter has changed
    (an EMA update, ``load_state_dict``) or moved."""
    key = _versions(unet)
    cache = getattr(unet, "_packed", None)
    if cache is None or cache[0] != key:
        with torch.no_grad():
            cache = (key, PackedUNet(unet))
        object.__setattr__(unet, "_packed", cache)  # not a submodule, not in the state dict
    return cache[1]
