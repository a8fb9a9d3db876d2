"""Test stand-in for ``inference/models/grconvnet3.py`` of skumra/robotic-grasping as it was when
the released ``trained-models/*-grconvnet3-*`` files were saved: ``GenerativeResnet`` and
``ResidualBlock`` both live in this module.

Loaded by ``authors_grconvnet.py`` under the module name ``inference.models.grconvnet3`` so that
``torch.save(model)`` writes exactly the class paths of the released files.  Layer names, kernel
sizes, strides, paddings and the order the layers are created in follow the authors' file
(facts only; the code is written for these tests).
"""

import torch.nn as nn
import torch.nn.functional as F

_HEADS = ("pos", "cos", "sin", "width")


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


class GenerativeResnet(nn.Module):
    """GR-ConvNet3 with the authors' constructor arguments and attribute names."""

    def __init__(self, input_channels=4, output_channels=1, channel_size=32, dropout=False,
                 prob=0.0):
        super().__init__()
        c = channel_size
        self.conv1 = nn.Conv2d(input_channels, c, kernel_size=9, stride=1, padding=4)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, 2 * c, kernel_size=4, stride=2, padding=1)
        self.bn2 = nn.BatchNorm2d(2 * c)
        self.conv3 = nn.Conv2d(2 * c, 4 * c, kernel_size=4, stride=2, padding=1)
        self.bn3 = nn.BatchNorm2d(4 * c)
        # the module-level name, so a loader may swap in grasp_model.ResidualBlock (the
        # repository's current layout, where grconvnet3 imports it from there)
        block = globals()["ResidualBlock"]
        for i in range(1, 6):
            setattr(self, f"res{i}", block(4 * c, 4 * c))
        self.conv4 = nn.ConvTranspose2d(4 * c, 2 * c, kernel_size=4, stride=2, padding=1,
                                        output_padding=1)
        self.bn4 = nn.BatchNorm2d(2 * c)
        self.conv5 = nn.ConvTranspose2d(2 * c, c, kernel_size=4, stride=2, padding=2,
                                        output_padding=1)
        self.bn5 = nn.BatchNorm2d(c)
        self.conv6 = nn.ConvTranspose2d(c, c, kernel_size=9, stride=1, padding=4)
        for head in _HEADS:
            setattr(self, f"{head}_output", nn.Conv2d(c, output_channels, kernel_size=2))
        self.dropout = dropout
        for name in ("pos", "cos", "sin", "wid"):
            setattr(self, f"dropout_{name}", nn.Dropout(p=prob))
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def forward(self, x_in):
        x = F.relu(self.bn1(self.conv1(x_in)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        for i in range(1, 6):
            x = getattr(self, f"res{i}")(x)
        x = F.relu(self.bn4(self.conv4(x)))
        x = F.relu(self.bn5(self.conv5(x)))
        x = self.conv6(x)
        drops = (self.dropout_pos, self.dropout_cos, self.dropout_sin, self.dropout_wid)
        return tuple(getattr(self, f"{head}_output")(drop(x) if self.dropout else x)
                     for head, drop in zip(_HEADS, drops, strict=True))
