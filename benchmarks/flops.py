"""Arithmetic of one training update, for the benchmarks' peak fractions: matmul and convolution multiply-adds
x 2, the backward pass counted as twice the forward wherever gradients reach weights. Elementwise work is left
out (it is memory traffic, not arithmetic).

Sizes are a dict: deter, hidden, stoch, classes, depth, head_layers, bins, batch, length, image, horizon.
"""
import time

import torch


def mlp(inputs, units, layers, outputs):
    """Multiply-adds x 2 of one row through `layers` hidden layers of `units`, then a Linear to `outputs`."""
    widths = [inputs] + [units] * layers + [outputs]
    return 2 * sum(a * b for a, b in zip(widths, widths[1:]))


def advance(c):
    """One row through a branch's deterministic step: the input layer and the GRU gates."""
    latent, h, deter = c["stoch"] * c["classes"], c["hidden"], c["deter"]
    return 2 * ((latent + 2) * h + (deter + h) * 3 * deter)


def world_model_flops(c):
    """One single-scale world-model update: encoder, RSSM posterior pass, decoder, reward and continue heads."""
    frames = c["batch"] * c["length"]
    d, img, h, deter, layers = c["depth"], c["image"], c["hidden"], c["deter"], c["head_layers"]
    chans = [3, d, 2 * d, 4 * d, 8 * d]
    enc = sum(2 * chans[i] * chans[i + 1] * 16 * (img // 2 ** (i + 1)) ** 2 for i in range(4))
    dec = sum(2 * chans[4 - i] * chans[3 - i] * 16 * (img // 2 ** (4 - i)) ** 2 for i in range(4))
    latent, embed = c["stoch"] * c["classes"], 8 * d * (img // 16) ** 2
    feat = deter + latent
    step = advance(c) + mlp(deter, h, 1, latent) + mlp(deter + embed, h, 1, latent)
    heads = 2 * feat * embed + mlp(feat, h, layers, c["bins"]) + mlp(feat, h, layers, 1)
    return 3 * frames * (enc + dec + step + heads)


def behavior_flops(c):
    """Single-scale behaviour learning with REINFORCE from every posterior state: the rollout under no-grad but for
    the actor, the reward and continue heads, the critic (trained) and the slow critic over the imagined states."""
    starts, horizon = c["batch"] * c["length"], c["horizon"]
    h, deter, layers = c["hidden"], c["deter"], c["head_layers"]
    latent = c["stoch"] * c["classes"]
    feat = deter + latent
    actor = mlp(feat, h, layers, 4)
    imagine = advance(c) + mlp(deter, h, 1, latent)
    head = mlp(feat, h, layers, c["bins"])
    rollout = starts * horizon * (3 * actor + imagine)
    heads = starts * (horizon + 1) * (head + mlp(feat, h, layers, 1))
    critics = starts * (horizon + 1) * 3 * head + starts * horizon * head
    return rollout + heads + critics


def sgemm_peak():
    """FLOP/s of a 2048 x 2048 float matmul on this machine now (torch's threads as set)."""
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b
    start, n = time.perf_counter(), 10
    for _ in range(n):
        a @ b
    return n * 2 * 2048 ** 3 / (time.perf_counter() - start)
