"""``JointDetector``: YOLOv8-style anchor-free detector with ECA attention and a BiFPN neck.

Backbone: Conv-BN-SiLU stem, C2f stages (Jocher et al., YOLOv8 layout) and SPPF; an ECA module
(Wang et al. 2020) follows every backbone C2f when ``eca=True``. Neck: PAN (YOLOv8) or BiFPN
(Tan et al. 2020) with fast normalised weighted fusion ``O = Σ w_i I_i / (ε + Σ w_j)``,
``w_i = relu(param) ≥ 0`` initialised to 1, ε = 1e-4, same-level skip from the backbone into
the bottom-up node. Head: decoupled box (DFL, ``reg_max`` bins per side) and class branches on
strides 8/16/32.

Forward returns a list of three maps ``(B, 4*reg_max + nc, H_i, W_i)``; see
:mod:`jointmap.detect.decode` for turning them into boxes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

STRIDES = (8, 16, 32)


@dataclass(frozen=True)
class DetectorConfig:
    width_mult: float = 0.25
    depth_mult: float = 0.33
    num_classes: int = 1
    eca: bool = True
    bifpn: bool = True
    reg_max: int = 16
    max_channels: int = 1024

    def to_dict(self) -> dict:
        return asdict(self)


CONFIGS = {
    "nano": DetectorConfig(width_mult=0.25, depth_mult=0.33),
    "small": DetectorConfig(width_mult=0.50, depth_mult=0.33),
}


def eca_kernel_size(channels: int, gamma: float = 2.0, b: float = 1.0) -> int:
    """ECA adaptive kernel ``k = |log2(C)/γ + b/γ|_odd`` (truncate, then bump even values)."""
    t = int(abs((math.log2(channels) + b) / gamma))
    return t if t % 2 else t + 1


class Conv(nn.Module):
    """Conv2d (no bias) + BatchNorm + SiLU."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.1)
        self.act = nn.SiLU()

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.bn(self.conv(x)))

    @torch.no_grad()
    def fuse(self) -> None:
        """Fold the BatchNorm (running statistics) into the convolution, for inference.

        ``BN(W * x) = gamma (W * x - mu) / sqrt(var + eps) + beta = W' * x + b'`` with
        ``W' = W gamma / sqrt(var + eps)`` and ``b' = beta - mu gamma / sqrt(var + eps)``
        (Ioffe & Szegedy 2015, eq. of the inference transform); the BN becomes an identity.
        """
        if isinstance(self.bn, nn.Identity):
            return
        bn, conv = self.bn, self.conv
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        fused = nn.Conv2d(
            conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
            conv.padding, groups=conv.groups, bias=True,
        )  # fmt: skip
        fused.weight.copy_(conv.weight * scale.reshape(-1, 1, 1, 1))
        fused.bias.copy_(bn.bias - bn.running_mean * scale)
        self.conv, self.bn = fused.to(conv.weight.device), nn.Identity()


class Bottleneck(nn.Module):
    def __init__(self, c: int, shortcut: bool = True):
        super().__init__()
        self.cv1 = Conv(c, c, 3)
        self.cv2 = Conv(c, c, 3)
        self.add = shortcut

    def forward(self, x: Tensor) -> Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C2f(nn.Module):
    """CSP bottleneck with two convolutions: split, n bottlenecks, concat every partial output."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = False):
        super().__init__()
        self.c = c2 // 2
        self.cv1 = Conv(c1, 2 * self.c, 1)
        self.cv2 = Conv((2 + n) * self.c, c2, 1)
        self.m = nn.ModuleList(Bottleneck(self.c, shortcut) for _ in range(n))

    def forward(self, x: Tensor) -> Tensor:
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class SPPF(nn.Module):
    def __init__(self, c1: int, c2: int, k: int = 5):
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c_ * 4, c2, 1)
        self.m = nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x: Tensor) -> Tensor:
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class ECA(nn.Module):
    """Efficient channel attention: ``x · σ(Conv1d_k(GAP(x)))``, k from :func:`eca_kernel_size`."""

    def __init__(self, channels: int, gamma: float = 2.0, b: float = 1.0):
        super().__init__()
        self.k = eca_kernel_size(channels, gamma, b)
        self.conv = nn.Conv1d(1, 1, self.k, padding=self.k // 2, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        y = x.mean((2, 3))[:, None, :]  # (B, 1, C)
        w = torch.sigmoid(self.conv(y))[:, 0, :, None, None]
        return x * w


class Backbone(nn.Module):
    def __init__(self, ch: list[int], n: list[int], eca: bool):
        super().__init__()

        def stage(c1, c2, reps):
            layers = [Conv(c1, c2, 3, 2), C2f(c2, c2, reps, shortcut=True)]
            if eca:
                layers.append(ECA(c2))
            return nn.Sequential(*layers)

        self.stem = Conv(3, ch[0], 3, 2)
        self.s2 = stage(ch[0], ch[1], n[0])
        self.s3 = stage(ch[1], ch[2], n[1])
        self.s4 = stage(ch[2], ch[3], n[2])
        self.s5 = stage(ch[3], ch[4], n[3])
        self.sppf = SPPF(ch[4], ch[4])

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        p3 = self.s3(self.s2(self.stem(x)))
        p4 = self.s4(p3)
        p5 = self.sppf(self.s5(p4))
        return p3, p4, p5


def _up(x: Tensor) -> Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="nearest")


class PAN(nn.Module):
    """YOLOv8 PAN-FPN neck: top-down concat fusion, then bottom-up concat fusion."""

    def __init__(self, c3: int, c4: int, c5: int, n: int):
        super().__init__()
        self.td4 = C2f(c5 + c4, c4, n)
        self.td3 = C2f(c4 + c3, c3, n)
        self.down3 = Conv(c3, c3, 3, 2)
        self.bu4 = C2f(c3 + c4, c4, n)
        self.down4 = Conv(c4, c4, 3, 2)
        self.bu5 = C2f(c4 + c5, c5, n)

    def forward(self, p3: Tensor, p4: Tensor, p5: Tensor) -> list[Tensor]:
        t4 = self.td4(torch.cat([_up(p5), p4], 1))
        o3 = self.td3(torch.cat([_up(t4), p3], 1))
        o4 = self.bu4(torch.cat([self.down3(o3), t4], 1))
        o5 = self.bu5(torch.cat([self.down4(o4), p5], 1))
        return [o3, o4, o5]


class WeightedFusion(nn.Module):
    """BiFPN fast normalised fusion ``Σ w_i x_i / (ε + Σ w_j)``, ``w = relu(param)``, init 1."""

    def __init__(self, n_inputs: int, eps: float = 1e-4):
        super().__init__()
        self.w = nn.Parameter(torch.ones(n_inputs))
        self.eps = eps

    def forward(self, xs: list[Tensor]) -> Tensor:
        w = F.relu(self.w)
        w = w / (w.sum() + self.eps)
        return sum(wi * xi for wi, xi in zip(w, xs, strict=True))


class BiFPN(nn.Module):
    """One BiFPN layer on P3-P5 (YOLOv8 channel widths kept).

    Top-down: ``P4td = C2f(fuse(P4, up(P5)))``, ``P3out = C2f(fuse(P3, up(P4td)))``.
    Bottom-up: ``P4out = C2f(fuse(P4, P4td, down(P3out)))`` (the same-level skip from the
    backbone), ``P5out = C2f(fuse(P5, down(P4out)))``. 1x1 convs match channel counts before
    every weighted sum.
    """

    def __init__(self, c3: int, c4: int, c5: int, n: int):
        super().__init__()
        self.p5_to4 = Conv(c5, c4, 1)
        self.f4td = WeightedFusion(2)
        self.td4 = C2f(c4, c4, n)
        self.p4_to3 = Conv(c4, c3, 1)
        self.f3 = WeightedFusion(2)
        self.td3 = C2f(c3, c3, n)
        self.down3 = Conv(c3, c4, 3, 2)
        self.f4 = WeightedFusion(3)
        self.bu4 = C2f(c4, c4, n)
        self.down4 = Conv(c4, c5, 3, 2)
        self.f5 = WeightedFusion(2)
        self.bu5 = C2f(c5, c5, n)

    def forward(self, p3: Tensor, p4: Tensor, p5: Tensor) -> list[Tensor]:
        t4 = self.td4(self.f4td([p4, _up(self.p5_to4(p5))]))
        o3 = self.td3(self.f3([p3, _up(self.p4_to3(t4))]))
        o4 = self.bu4(self.f4([p4, t4, self.down3(o3)]))
        o5 = self.bu5(self.f5([p5, self.down4(o4)]))
        return [o3, o4, o5]


class DetectHead(nn.Module):
    """Decoupled anchor-free head: per level a box branch (4·reg_max DFL logits) + cls branch."""

    def __init__(self, ch: tuple[int, ...], nc: int, reg_max: int = 16):
        super().__init__()
        self.nc, self.reg_max = nc, reg_max
        c2 = max(16, ch[0] // 4, reg_max * 4)
        c3 = max(ch[0], min(nc, 100))
        self.box = nn.ModuleList(
            nn.Sequential(Conv(c, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * reg_max, 1))
            for c in ch
        )
        self.cls = nn.ModuleList(
            nn.Sequential(Conv(c, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1)) for c in ch
        )
        self.init_bias()

    def init_bias(self, img_size: int = 640) -> None:
        for b, c, s in zip(self.box, self.cls, STRIDES, strict=True):
            nn.init.constant_(b[-1].bias, 1.0)
            # prior: ~5 objects per image of ``img_size`` spread over the level's cells
            nn.init.constant_(c[-1].bias, math.log(5 / self.nc / (img_size / s) ** 2))

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
        return [
            torch.cat([b(x), c(x)], 1) for x, b, c in zip(feats, self.box, self.cls, strict=True)
        ]


class JointDetector(nn.Module):
    """Improved YOLOv8 for discontinuity detection.

    ``JointDetector(width_mult, depth_mult, num_classes=1, eca=True, bifpn=True)``;
    ``JointDetector.from_config("nano" | "small" | DetectorConfig | dict)``.
    """

    strides = STRIDES

    def __init__(
        self,
        width_mult: float = 0.25,
        depth_mult: float = 0.33,
        num_classes: int = 1,
        eca: bool = True,
        bifpn: bool = True,
        reg_max: int = 16,
        max_channels: int = 1024,
    ):
        super().__init__()
        self.config = DetectorConfig(
            float(width_mult),
            float(depth_mult),
            int(num_classes),
            bool(eca),
            bool(bifpn),
            int(reg_max),
            int(max_channels),
        )
        ch = [
            max(8, int(round(min(c, max_channels) * width_mult / 8)) * 8)
            for c in (64, 128, 256, 512, 1024)
        ]
        n = [max(1, round(r * depth_mult)) for r in (3, 6, 6, 3)]
        self.backbone = Backbone(ch, n, eca)
        neck = BiFPN if bifpn else PAN
        self.neck = neck(ch[2], ch[3], ch[4], n[0])
        self.head = DetectHead((ch[2], ch[3], ch[4]), num_classes, reg_max)
        self.nc, self.reg_max = num_classes, reg_max

    @classmethod
    def from_config(cls, cfg: str | DetectorConfig | dict, **overrides) -> JointDetector:
        if isinstance(cfg, str):
            if cfg not in CONFIGS:
                raise ValueError(f"unknown detector config {cfg!r}; known: {sorted(CONFIGS)}")
            cfg = CONFIGS[cfg]
        d = cfg.to_dict() if isinstance(cfg, DetectorConfig) else dict(cfg)
        d.update(overrides)
        return cls(**d)

    def forward(self, x: Tensor) -> list[Tensor]:
        return self.head(self.neck(*self.backbone(x)))

    def fuse(self) -> JointDetector:
        """Fold every Conv's BatchNorm into its convolution (inference only: the fused model
        gives the same outputs in eval mode, runs faster on the CPU, and can no longer be
        trained or saved as a checkpoint of this configuration)."""
        self.eval()
        for m in self.modules():
            if isinstance(m, Conv):
                m.fuse()
        self.fused = True
        return self

    def count_parameters(self, trainable_only: bool = True) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)
