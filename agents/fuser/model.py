"""TransFuser-style network: a camera encoder shared by the three views, a lidar BEV branch, fusion,
and a GRU that decodes 4 ego-frame waypoints 0.5 s apart conditioned on the target point; a second
GRU decodes the path ahead, N_PATH points 1 m apart (TransFuser++'s speed-free steering target).

`extra_heads=True` adds the InterFuser-style outputs used by the `safety` agent: a traffic-rule
state (red light, stop sign) and a 20 x 20 object density grid (occupancy, vx, vy)."""

from __future__ import annotations

import torch
from torch import nn

from agents.labels import N_PATH

N_WAYPOINTS = 4
N_MEAS = 8  # speed, target point (2), command one-hot (4), seconds stood still
# Inputs the network actually sees: target point, command and standstill time. Speed is masked out:
# with it the network learned "standing still -> stay still" (the inertia problem of imitation
# learning, Codevilla et al. 2019) and never left a stop line; without it it must judge from the
# cameras and lidar whether the way is clear (the standstill time says whether a stop sign was served).
MEAS_USED = torch.tensor([0.0, 1, 1, 1, 1, 1, 1, 1])
DENSITY = 20


def _conv(cin: int, cout: int, k: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CameraEncoder(nn.Module):
    """(B, 3, 48, 80) -> (B, 192), keeping a coarse 3 x 5 spatial layout."""

    def __init__(self, dim: int = 192) -> None:
        super().__init__()
        self.net = nn.Sequential(_conv(3, 32, 5, 2), _conv(32, 64, 3, 2), _conv(64, 96, 3, 2), _conv(96, 128, 3, 1), nn.AdaptiveAvgPool2d((3, 5)))
        self.fc = nn.Linear(128 * 15, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.fc(self.net(x).flatten(1)))


class BEVEncoder(nn.Module):
    """(B, 2, 64, 64) lidar histogram -> (B, 192)."""

    def __init__(self, dim: int = 192) -> None:
        super().__init__()
        self.net = nn.Sequential(_conv(2, 32, 5, 2), _conv(32, 64, 3, 2), _conv(64, 96, 3, 2), _conv(96, 128, 3, 2))
        self.fc = nn.Linear(128 * 16, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.fc(self.net(x).flatten(1)))


class FuserNet(nn.Module):
    """The TransFuser-style network: one camera encoder over the three cameras and a LiDAR BEV encoder, fused with the
    measurements; two GRUs roll out the waypoints and the path (with extra_heads, also the safety agent's heads)."""

    def __init__(self, extra_heads: bool = False, hidden: int = 256) -> None:
        super().__init__()
        self.extra_heads = extra_heads
        self.camera = CameraEncoder()
        self.bev = BEVEncoder()
        self.meas = nn.Sequential(nn.Linear(N_MEAS, 64), nn.ReLU(inplace=True))
        self.fuse = nn.Sequential(nn.Linear(3 * 192 + 192 + 64, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden), nn.ReLU(inplace=True))
        self.gru = nn.GRUCell(4, hidden)
        self.delta = nn.Linear(hidden, 2)
        self.path_gru = nn.GRUCell(4, hidden)
        self.path_delta = nn.Linear(hidden, 2)
        if extra_heads:
            self.rule = nn.Linear(hidden, 2)
            self.density = nn.Linear(hidden, 3 * DENSITY * DENSITY)

    def forward(self, cams: torch.Tensor, bev: torch.Tensor, meas: torch.Tensor) -> dict[str, torch.Tensor]:
        """cams (B, 3 views, 3, H, W) in [-0.5, 0.5]; bev (B, 2, 64, 64) in [0, 1]; meas (B, 8) normalised."""
        b = cams.shape[0]
        h = self.features(cams, bev, meas)
        target = meas[:, 1:3]
        res = {"waypoints": self._decode(self.gru, self.delta, h, target, N_WAYPOINTS), "path": self._decode(self.path_gru, self.path_delta, h, target, N_PATH)}
        if self.extra_heads:
            res["rule"] = self.rule(h)
            res["density"] = self.density(h).view(b, 3, DENSITY, DENSITY)
        return res

    def features(self, cams: torch.Tensor, bev: torch.Tensor, meas: torch.Tensor) -> torch.Tensor:
        """The fused (B, hidden) feature every head reads: camera views, lidar BEV and measurements."""
        b, v = cams.shape[:2]
        f_cam = self.camera(cams.flatten(0, 1)).view(b, v * 192)
        return self.fuse(torch.cat([f_cam, self.bev(bev), self.meas(meas * MEAS_USED.to(meas.device))], dim=1))

    @staticmethod
    def _decode(gru: nn.GRUCell, delta: nn.Linear, h: torch.Tensor, target: torch.Tensor, steps: int) -> torch.Tensor:
        """Autoregressive points: each step adds an offset to the last, conditioned on the target point."""
        wp = torch.zeros(h.shape[0], 2, device=h.device)
        out, hx = [], h
        for _ in range(steps):
            hx = gru(torch.cat([wp, target], dim=1), hx)
            wp = wp + delta(hx)
            out.append(wp)
        return torch.stack(out, dim=1) * WP_SCALE


WP_SCALE = 10.0  # the decoder works in tens of metres
