"""Weight initialisation shared by the zoo (``baselines/``) and the training stage (the force warm-up)."""

from __future__ import annotations


def he_init_(net):
    """He (Kaiming) normal init, ``N(0, 2 / fan_in)``, of every conv and linear layer of ``net``; zero biases.
    Returns ``net``."""
    from torch import nn

    for m in net.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            nn.init.kaiming_normal_(m.weight, mode="fan_in", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return net
