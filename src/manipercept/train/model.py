"""The built-in detector's network: a small convolutional backbone trained from scratch, a
CenterNet-style head at an eighth of the input's size and YOLACT-style mask prototypes at a
quarter.

Per output cell (stride 8) it predicts a heatmap per class (an object's centre peaks), the
distances from the pixel to its object's box sides (left, top, right, bottom, input pixels:
TTFNet's form of CenterNet's size and offset, trained on every pixel near the centre, not only
the peak, so it learns in fewer epochs) and K mask coefficients; beside them K prototype masks.
An object's mask is sigmoid(coefficients at its peak . prototypes), cut to its box.

The exported graph (``ExportGraph``) also finds the peaks: a heatmap value survives only where
it is the maximum of its 3x3 neighbourhood (CenterNet's NMS), the rest is numpy
(``detect/learned.py``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional

HEAD_STRIDE = 8  # heatmap, boxes and coefficients
PROTO_STRIDE = 4  # mask prototypes
BOX_SCALE = 16.0  # box distances are relu(output) * BOX_SCALE input pixels (TTFNet's base)
PRIOR = 0.1  # the heatmap's initial probability: a stable start for the focal loss (CenterNet)


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CenterMaskNet(nn.Module):
    """Input (B, 3, H, W) RGB in [0, 1], or (B, 4, H, W) with the depth input
    (``detect/learned.py: depth_input``) as the fourth channel; H and W multiples of 16.

    Args:
        classes: number of classes C.
        channels: input channels, 3 (RGB) or 4 (RGB-D).
        coefficients: number of mask prototypes K.
        width: channels of the first stage; the others are multiples of it.
    """

    def __init__(self, classes: int, coefficients: int = 8, width: int = 16, channels: int = 3) -> None:
        super().__init__()
        c1, c2, c3, c4 = width, 3 * width // 2, 3 * width, 6 * width
        self.classes, self.coefficients, self.channels = classes, coefficients, channels
        self.stage4 = nn.Sequential(_conv(channels, c1, 2), _conv(c1, c2, 2))
        self.stage8 = nn.Sequential(_conv(c2, c3, 2), _conv(c3, c3))
        # Dilated convolutions widen the view at 1/16 to the largest objects (~half the input).
        self.stage16 = nn.Sequential(_conv(c3, c4, 2), _conv(c4, c4), _conv(c4, c4, dilation=2),
                                     _conv(c4, c4, dilation=4))
        self.reduce16, self.lateral8, self.smooth8 = nn.Conv2d(c4, c3, 1), nn.Conv2d(c3, c3, 1), _conv(c3, c3)
        self.head = nn.Sequential(_conv(c3, 4 * width), nn.Conv2d(4 * width, classes + 4 + coefficients, 1))
        self.reduce8, self.lateral4 = nn.Conv2d(c3, c2, 1), nn.Conv2d(c2, c2, 1)
        self.protos = nn.Sequential(_conv(c2, c1), nn.Conv2d(c1, coefficients, 1))
        last = self.head[-1]
        assert isinstance(last, nn.Conv2d) and last.bias is not None
        nn.init.constant_(last.bias[:classes], float(torch.logit(torch.tensor(PRIOR))))

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Heatmap logits (B, C, H/8, W/8), box distances (B, 4, H/8, W/8) in input pixels, mask
        coefficients (B, K, H/8, W/8) and prototypes (B, K, H/4, W/4)."""
        f4 = self.stage4(image)
        f8 = self.stage8(f4)
        f16 = self.stage16(f8)
        p8 = self.smooth8(functional.interpolate(self.reduce16(f16), scale_factor=2.0) + self.lateral8(f8))
        out = self.head(p8)
        p4 = functional.interpolate(self.reduce8(p8), scale_factor=2.0) + self.lateral4(f4)
        c = self.classes
        boxes = functional.relu(out[:, c:c + 4]) * BOX_SCALE
        return out[:, :c], boxes, out[:, c + 4:], self.protos(p4)


class ExportGraph(nn.Module):
    """What the ONNX file holds: the network (its colour and, for RGB-D, depth inputs joined),
    the heatmap's sigmoid and its 3x3 peak filter."""

    def __init__(self, net: CenterMaskNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        logits, boxes, coefficients, protos = self.net(torch.cat(inputs, dim=1))
        heat = torch.sigmoid(logits)
        peaks = heat * (functional.max_pool2d(heat, 3, 1, 1) == heat).to(heat.dtype)
        return peaks, boxes, coefficients, protos
