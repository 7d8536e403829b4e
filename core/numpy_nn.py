"""Inference layers in numpy, copied from trained torch modules: the same bits on any x86-64 CPU with AVX2 and FMA.

torch's CPU kernels differ between machines in ways the project cannot pin: MKL honours `MKL_CBWR=AVX2`
only on Intel CPUs (on AMD it silently runs its AUTO branch, `MKL_VERBOSE` prints `CNR:AUTO`), and
oneDNN promises bit-identical results only on the same platform. numpy's OpenBLAS, held at its Haswell
kernels (`OPENBLAS_CORETYPE`, one thread, core.cpu), uses compile-time block sizes for that core type,
so every such CPU runs the same instructions in the same order. Training stays in torch; the agents
(agents/fuser/numpy_net.py) and the detectors drive on these copies. Images are channels-last (B, H, W, C).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import erf
from torch import nn


def _f64(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy().astype(np.float64)  # constants are folded in float64, then rounded to float32 once


class Conv:
    """Conv2d (+ eval BatchNorm folded in) (+ ReLU) as one im2col matmul on channels-last images."""

    def __init__(self, conv: nn.Conv2d, bn: nn.BatchNorm2d | None = None, relu: bool = True) -> None:
        w = _f64(conv.weight)
        b = np.zeros(w.shape[0]) if conv.bias is None else _f64(conv.bias)
        if bn is not None:
            scale = _f64(bn.weight) / np.sqrt(_f64(bn.running_var) + bn.eps)  # in numpy: torch's sqrt is MKL's
            w = w * scale[:, None, None, None]
            b = _f64(bn.bias) - (_f64(bn.running_mean) - b) * scale
        self.k, self.stride, self.pad, self.relu = conv.kernel_size[0], conv.stride[0], conv.padding[0], relu
        self.w = np.ascontiguousarray(w.transpose(2, 3, 1, 0).reshape(-1, w.shape[0]), dtype=np.float32)  # (k*k*Cin, Cout)
        self.b = b.astype(np.float32)

    def __call__(self, x: np.ndarray, columns: np.ndarray | None = None) -> np.ndarray:
        """(B, H, W, Cin) -> (B, H', W', Cout); `columns`: `self.columns(x)` where the caller already has them."""
        b, h, w = x.shape[0], *self.out_size(x.shape)
        y = (self.columns(x) if columns is None else columns) @ self.w
        y += self.b
        if self.relu:
            relu_(y)
        return y.reshape(b, h, w, -1)

    def out_size(self, shape: tuple[int, ...]) -> tuple[int, int]:
        """The output's (H', W') for an input of `shape` (B, H, W, Cin)."""
        p, k, s = self.pad, self.k, self.stride
        return (shape[1] + 2 * p - k) // s + 1, (shape[2] + 2 * p - k) // s + 1

    def columns(self, x: np.ndarray) -> np.ndarray:
        """im2col: (B, H, W, Cin) -> (B * H' * W', k * k * Cin), each row one window in (i, j, Cin) order. Two
        convolutions of the same kernel, stride and padding share them (a block's first convolution and its shortcut)."""
        k, s = self.k, self.stride
        (b, _, _, c), (h, w) = x.shape, self.out_size(x.shape)
        xp = padded(x, self.pad, 0.0)
        sb, sh, sw, sc = xp.strides
        windows = np.ndarray((b, h, w, k, k, c), xp.dtype, xp, 0, (sb, s * sh, s * sw, sh, sw, sc))  # a view of xp
        cols = np.empty((b * h * w, k * k * c), xp.dtype)
        cols.reshape(windows.shape)[...] = windows  # one copy, no temporaries
        return cols

    def same_columns(self, other: Conv) -> bool:
        """Whether `other` reads the same im2col columns of an input as this convolution."""
        return (self.k, self.stride, self.pad) == (other.k, other.stride, other.pad)


ZERO_RUN = 4096
_ZEROS = np.zeros(ZERO_RUN, np.float32)  # read-only zeros for relu_, small enough to stay in cache
_ZEROS.flags.writeable = False


def relu_(x: np.ndarray) -> np.ndarray:
    """ReLU in place, x returned: np.maximum(x, 0.0, out=x) to the bit (every float32 pattern checked, -0.0 and NaNs
    included), against runs of zeros: numpy's maximum with a scalar operand has no vector loop (about 5x slower)."""
    if x.dtype != np.float32 or not x.flags.c_contiguous or x.size < 512:  # small: the scalar's overhead is less
        return np.maximum(x, 0.0, out=x)
    flat = x.reshape(-1)
    whole = len(flat) - len(flat) % ZERO_RUN
    if whole:
        runs = flat[:whole].reshape(-1, ZERO_RUN)
        np.maximum(runs, _ZEROS, out=runs)
    if whole < len(flat):
        rest = flat[whole:]
        np.maximum(rest, _ZEROS[: len(rest)], out=rest)
    return x


def padded(x: np.ndarray, pad: int, value: float) -> np.ndarray:
    """(B, H, W, C) with `pad` rows and columns of `value` on each side (np.pad's constant mode, in one copy), C-contiguous."""
    if pad == 0:
        return np.ascontiguousarray(x)
    b, h, w, c = x.shape
    out = np.full((b, h + 2 * pad, w + 2 * pad, c), value, x.dtype)
    out[:, pad : pad + h, pad : pad + w] = x
    return out


class BasicBlock:
    """ResNet's basic block (detectors.ad2.BasicBlock): relu(bn2(conv2(relu(bn1(conv1 x)))) + shortcut)."""

    def __init__(self, block: nn.Module) -> None:
        self.conv1 = Conv(block.conv1, block.bn1)
        self.conv2 = Conv(block.conv2, block.bn2, relu=False)
        self.down = None if block.down is None else Conv(block.down[0], block.down[1], relu=False)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        shared = self.down is not None and self.conv1.same_columns(self.down)
        columns = self.conv1.columns(x) if shared else None
        out = self.conv2(self.conv1(x, columns))
        out += x if self.down is None else self.down(x, columns)
        return relu_(out)


def max_pool(x: np.ndarray, k: int, stride: int, pad: int) -> np.ndarray:
    """MaxPool2d(k, stride, pad) on (B, H, W, C): the maximum over the window, padding counts as -inf."""
    h, w = (x.shape[1] + 2 * pad - k) // stride + 1, (x.shape[2] + 2 * pad - k) // stride + 1
    xp = padded(x, pad, -np.inf)
    windows = [xp[:, i : i + stride * h : stride, j : j + stride * w : stride] for i in range(k) for j in range(k)]
    out = windows[0].copy()
    for window in windows[1:]:  # the maximum is exact: the order is free, and each step writes in place
        np.maximum(out, window, out=out)
    return out


class ResNet:
    """A ResNet-style trunk (AD²'s image encoder, CyberDet): the stem (Conv2d, BatchNorm2d, ReLU, MaxPool2d), basic
    blocks, the global average pool and a Linear; (B, H, W, C) -> (B, F)."""

    def __init__(self, stem: nn.Sequential, blocks: nn.Sequential, fc: nn.Linear) -> None:
        conv, bn, _, pool = stem
        self.stem, self.pool = Conv(conv, bn), (pool.kernel_size, pool.stride, pool.padding)
        self.blocks = [BasicBlock(b) for b in blocks]
        self.fc = linear(fc)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = max_pool(self.stem(x), *self.pool)
        for block in self.blocks:
            x = block(x)
        return self.fc(x.mean(axis=(1, 2)))


def block_mean(x: np.ndarray, out: tuple[int, int]) -> np.ndarray:
    """AdaptiveAvgPool2d (or area interpolation) where the output divides the input: the mean of equal blocks;
    (B, H, W, C) -> (B, oh, ow, C)."""
    b, h, w, c = x.shape
    assert h % out[0] == 0 and w % out[1] == 0, (x.shape, out)
    return x.reshape(b, out[0], h // out[0], out[1], w // out[1], c).mean(axis=(2, 4))


class Linear:
    """x @ W.T + b, from an nn.Linear's (or a GRU gate block's) weight and bias."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        self.w = np.ascontiguousarray(weight.detach().numpy().T)
        self.b = bias.detach().numpy().copy()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return x @ self.w + self.b


def linear(layer: nn.Linear) -> Linear:
    """A copy of an nn.Linear."""
    return Linear(layer.weight, layer.bias)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """The logistic function."""
    return 1.0 / (1.0 + np.exp(-x))


def gelu(x: np.ndarray) -> np.ndarray:
    """nn.GELU() (the exact, erf form)."""
    return x * np.float32(0.5) * (np.float32(1.0) + erf(x * np.float32(1.0 / np.sqrt(2.0))).astype(x.dtype))


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Softmax along `axis`, shifted by the maximum."""
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


class GRUCell:
    """torch.nn.GRUCell's update (gates r, z, n in that order)."""

    def __init__(self, cell: nn.GRUCell) -> None:
        self.ih, self.hh = Linear(cell.weight_ih, cell.bias_ih), Linear(cell.weight_hh, cell.bias_hh)

    def __call__(self, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        gi, gh = self.ih(x), self.hh(h)
        n_h = h.shape[1]
        rz = sigmoid(gi[:, : 2 * n_h] + gh[:, : 2 * n_h])  # r and z in one pass: elementwise, each gate's values the same
        r, z = rz[:, :n_h], rz[:, n_h:]
        n = np.tanh(gi[:, 2 * n_h :] + r * gh[:, 2 * n_h :])
        return (1.0 - z) * n + z * h


class LayerNorm:
    """nn.LayerNorm over the last axis (biased variance, as torch)."""

    def __init__(self, norm: nn.LayerNorm) -> None:
        self.w, self.b, self.eps = norm.weight.detach().numpy().copy(), norm.bias.detach().numpy().copy(), np.float32(norm.eps)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        d = x - x.mean(axis=-1, keepdims=True)
        return d / np.sqrt((d * d).mean(axis=-1, keepdims=True) + self.eps) * self.w + self.b


class SelfAttention:
    """nn.MultiheadAttention(batch_first=True) called as attn(x, x, x): (B, N, E) -> (B, N, E)."""

    def __init__(self, attn: nn.MultiheadAttention) -> None:
        assert attn.batch_first and attn._qkv_same_embed_dim and attn.bias_k is None, "only plain batch-first self-attention"
        self.heads = attn.num_heads
        self.qkv = Linear(attn.in_proj_weight, attn.in_proj_bias)
        self.out = linear(attn.out_proj)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        b, n, e = x.shape
        d = e // self.heads
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, d).transpose(2, 0, 3, 1, 4)  # each (B, heads, N, d)
        att = softmax((q * np.float32(1.0 / np.sqrt(d))) @ k.transpose(0, 1, 3, 2))
        return self.out((att @ v).transpose(0, 2, 1, 3).reshape(b, n, e))
