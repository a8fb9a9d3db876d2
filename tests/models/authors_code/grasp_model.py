"""Test stand-in for ``inference/models/grasp_model.py`` of skumra/robotic-grasping (its current
layout: ``ResidualBlock`` moved here from ``grconvnet3.py``).  Loaded as
``inference.models.grasp_model`` by ``authors_grconvnet.py``; code written for these tests."""

import torch.nn as nn
import torch.nn.functional as F


class ResidualBlock(nn.Module):
    """conv 3x3 -> BN -> ReLU -> conv 3x3 -> BN, plus the input."""

    def __init__(self, in_channels, out_channels, kernel_size=3):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, kernel_size, padding=1)
        self.bn1 = nn.BatchNorm2d(in_channels)
        self.conv2 = nn.Conv2d(in_channels, out_channels, kernel_size, padding=1)
        self.bn2 = nn.BatchNorm2d(in_channels)

    def forward(self, x_in):
        h = F.relu(self.bn1(self.conv1(x_in)))
        return x_in + self.bn2(self.conv2(h))
