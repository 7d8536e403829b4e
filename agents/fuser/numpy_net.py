"""`FuserNet`'s forward pass in numpy, for driving: the same bits on any x86-64 CPU (issue 19).

torch's CPU kernels differ between machines in ways the project cannot pin: MKL honours `MKL_CBWR=AVX2`
only on Intel CPUs (on AMD it silently runs its AUTO branch, `MKL_VERBOSE` prints `CNR:AUTO`), and
oneDNN promises bit-identical results only on the same platform. numpy's OpenBLAS, held at its Haswell
kernels (`OPENBLAS_CORETYPE`, one thread, testbed.cpu), uses compile-time block sizes for that core type,
so every x86-64 CPU with AVX2 and FMA runs the same instructions in the same order. Training stays in torch;
`NumpyFuserNet(net)` copies an eval-mode `FuserNet`'s weights (BatchNorm folded into the convolutions).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from agents.fuser.model import DENSITY, MEAS_USED, N_WAYPOINTS, WP_SCALE, FuserNet
from agents.labels import N_PATH


def _f64(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy().astype(np.float64)


class Conv:
    """Conv2d (no bias) + eval BatchNorm + ReLU as one im2col matmul on channels-last images."""

    def __init__(self, block: nn.Sequential) -> None:
        conv, bn = block[0], block[1]
        scale = _f64(bn.weight) / np.sqrt(_f64(bn.running_var) + bn.eps)  # in numpy: torch's sqrt is MKL's
        w = _f64(conv.weight) * scale[:, None, None, None]
        self.k, self.stride, self.pad = conv.kernel_size[0], conv.stride[0], conv.padding[0]
        self.w = np.ascontiguousarray(w.transpose(2, 3, 1, 0).reshape(-1, w.shape[0]), dtype=np.float32)  # (k*k*Cin, Cout)
        self.b = (_f64(bn.bias) - _f64(bn.running_mean) * scale).astype(np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(B, H, W, Cin) -> (B, H', W', Cout)."""
        p, k, s = self.pad, self.k, self.stride
        b, h, w = x.shape[0], (x.shape[1] + 2 * p - k) // s + 1, (x.shape[2] + 2 * p - k) // s + 1
        xp = np.pad(x, ((0, 0), (p, p), (p, p), (0, 0)))
        cols = np.concatenate([xp[:, i:i + s * h:s, j:j + s * w:s] for i in range(k) for j in range(k)], axis=3)  # (B, H', W', k*k*Cin)
        return np.maximum(cols.reshape(b * h * w, -1) @ self.w + self.b, 0.0).reshape(b, h, w, -1)


class Linear:
    """x @ W.T + b, from an nn.Linear's (or a GRU gate block's) weight and bias."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        self.w = np.ascontiguousarray(weight.detach().numpy().T)
        self.b = bias.detach().numpy().copy()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return x @ self.w + self.b


class GRUCell:
    """torch.nn.GRUCell's update (gates r, z, n in that order)."""

    def __init__(self, cell: nn.GRUCell) -> None:
        self.ih, self.hh = Linear(cell.weight_ih, cell.bias_ih), Linear(cell.weight_hh, cell.bias_hh)

    def __call__(self, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        gi, gh = self.ih(x), self.hh(h)
        n_h = h.shape[1]
        r = _sigmoid(gi[:, :n_h] + gh[:, :n_h])
        z = _sigmoid(gi[:, n_h:2 * n_h] + gh[:, n_h:2 * n_h])
        n = np.tanh(gi[:, 2 * n_h:] + r * gh[:, 2 * n_h:])
        return (1.0 - z) * n + z * h


def _linear(layer: nn.Linear) -> Linear:
    return Linear(layer.weight, layer.bias)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _pool(x: np.ndarray, out: tuple[int, int]) -> np.ndarray:
    """AdaptiveAvgPool2d where the output divides the input: the mean of equal blocks; (B, H, W, C) -> (B, C, oh, ow)."""
    b, h, w, c = x.shape
    assert h % out[0] == 0 and w % out[1] == 0, (x.shape, out)
    return x.reshape(b, out[0], h // out[0], out[1], w // out[1], c).mean(axis=(2, 4)).transpose(0, 3, 1, 2)


class NumpyFuserNet:
    """Inference-only copy of a FuserNet: `net(cams, bev, meas)` with numpy arrays, the same outputs (to float rounding)."""

    def __init__(self, net: FuserNet) -> None:
        assert not net.training, "copy an eval-mode network (BatchNorm's running statistics)"
        self.extra_heads = net.extra_heads
        self.cam = [Conv(m) for m in net.camera.net[:4]]
        self.cam_pool = net.camera.net[4].output_size
        self.cam_fc = _linear(net.camera.fc)
        self.bev = [Conv(m) for m in net.bev.net]
        self.bev_fc = _linear(net.bev.fc)
        self.meas = _linear(net.meas[0])
        self.fuse = [_linear(net.fuse[0]), _linear(net.fuse[2])]
        self.gru, self.delta = GRUCell(net.gru), _linear(net.delta)
        self.path_gru, self.path_delta = GRUCell(net.path_gru), _linear(net.path_delta)
        self.meas_used = MEAS_USED.numpy()
        if self.extra_heads:
            self.rule, self.density = _linear(net.rule), _linear(net.density)

    def __call__(self, cams: np.ndarray, bev: np.ndarray, meas: np.ndarray) -> dict[str, np.ndarray]:
        """cams (B, 3 views, 3, H, W), bev (B, 2, 64, 64), meas (B, 8), as FuserNet.forward takes them."""
        b, v = cams.shape[:2]
        x = cams.reshape(b * v, *cams.shape[2:]).transpose(0, 2, 3, 1)
        for conv in self.cam:
            x = conv(x)
        f_cam = np.maximum(self.cam_fc(_pool(x, self.cam_pool).reshape(b * v, -1)), 0.0).reshape(b, -1)
        y = bev.transpose(0, 2, 3, 1)
        for conv in self.bev:
            y = conv(y)
        f_bev = np.maximum(self.bev_fc(y.transpose(0, 3, 1, 2).reshape(b, -1)), 0.0)
        f_meas = np.maximum(self.meas(meas * self.meas_used), 0.0)
        h = np.concatenate([f_cam, f_bev, f_meas], axis=1)
        for layer in self.fuse:
            h = np.maximum(layer(h), 0.0)
        target = meas[:, 1:3]
        res = {"waypoints": _decode(self.gru, self.delta, h, target, N_WAYPOINTS), "path": _decode(self.path_gru, self.path_delta, h, target, N_PATH)}
        if self.extra_heads:
            res["rule"] = self.rule(h)
            res["density"] = self.density(h).reshape(b, 3, DENSITY, DENSITY)
        return res


def _decode(gru: GRUCell, delta: Linear, h: np.ndarray, target: np.ndarray, steps: int) -> np.ndarray:
    """FuserNet._decode: autoregressive points, each an offset from the last."""
    wp = np.zeros((h.shape[0], 2), np.float32)
    out, hx = [], h
    for _ in range(steps):
        hx = gru(np.concatenate([wp, target], axis=1), hx)
        wp = wp + delta(hx)
        out.append(wp)
    return np.stack(out, axis=1) * np.float32(WP_SCALE)


def normalise(cams_u8: np.ndarray, bev_u8: np.ndarray, meas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """agents.fuser.model.normalise in numpy: uint8 cameras (B, 3, H, W, 3) and BEV counts, raw measurements -> inputs."""
    cams = cams_u8.transpose(0, 1, 4, 2, 3).astype(np.float32) / np.float32(255.0) - np.float32(0.5)
    bev = np.clip(bev_u8.astype(np.float32), 0, 10) / np.float32(10.0)
    m = meas.astype(np.float32, copy=True)
    m[:, 0] = m[:, 0] / np.float32(10.0)
    m[:, 1:3] = np.clip(m[:, 1:3] / np.float32(WP_SCALE) / np.float32(3.0), -2.0, 2.0)
    m[:, 7] = m[:, 7] / np.float32(5.0)
    return cams, bev, m
