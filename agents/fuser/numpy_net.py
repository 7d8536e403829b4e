"""`FuserNet`'s forward pass in numpy, for driving: the same bits on any x86-64 CPU (why: core.numpy_nn).

Training stays in torch; `NumpyFuserNet(net)` copies an eval-mode `FuserNet`'s weights (BatchNorm folded
into the convolutions).
"""

from __future__ import annotations

import numpy as np

from agents.fuser.model import DENSITY, MEAS_USED, N_WAYPOINTS, WP_SCALE, FuserNet
from agents.labels import N_PATH
from core.numpy_nn import Conv, GRUCell, Linear, block_mean, linear, relu_


class NumpyFuserNet:
    """Inference-only copy of a FuserNet: `net(cams, bev, meas)` with numpy arrays, the same outputs (to float rounding)."""

    def __init__(self, net: FuserNet) -> None:
        assert not net.training, "copy an eval-mode network (BatchNorm's running statistics)"
        self.extra_heads = net.extra_heads
        self.cam = [Conv(m[0], m[1]) for m in net.camera.net[:4]]
        self.cam_pool = net.camera.net[4].output_size
        self.cam_fc = linear(net.camera.fc)
        self.bev = [Conv(m[0], m[1]) for m in net.bev.net]
        self.bev_fc = linear(net.bev.fc)
        self.meas = linear(net.meas[0])
        self.fuse = [linear(net.fuse[0]), linear(net.fuse[2])]
        self.gru, self.delta = GRUCell(net.gru), linear(net.delta)
        self.path_gru, self.path_delta = GRUCell(net.path_gru), linear(net.path_delta)
        self.meas_used = MEAS_USED.numpy()
        if self.extra_heads:
            self.rule, self.density = linear(net.rule), linear(net.density)

    def camera_features(self, x: np.ndarray) -> np.ndarray:
        """The camera encoder: (N, H, W, 3) channels-last normalised images -> (N, F) features."""
        for conv in self.cam:
            x = conv(x)
        return relu_(self.cam_fc(block_mean(x, self.cam_pool).transpose(0, 3, 1, 2).reshape(len(x), -1)))

    def __call__(self, cams: np.ndarray, bev: np.ndarray, meas: np.ndarray) -> dict[str, np.ndarray]:
        """cams (B, 3 views, 3, H, W), bev (B, 2, 64, 64), meas (B, 8), as FuserNet.forward takes them."""
        b, v = cams.shape[:2]
        f_cam = self.camera_features(cams.reshape(b * v, *cams.shape[2:]).transpose(0, 2, 3, 1)).reshape(b, -1)
        y = bev.transpose(0, 2, 3, 1)
        for conv in self.bev:
            y = conv(y)
        f_bev = relu_(self.bev_fc(y.transpose(0, 3, 1, 2).reshape(b, -1)))
        f_meas = relu_(self.meas(meas * self.meas_used))
        h = np.concatenate([f_cam, f_bev, f_meas], axis=1)
        for layer in self.fuse:
            h = relu_(layer(h))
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
