"""The single-scale world-model update of sf-rssm written as plain PyTorch, for the speed comparison.

Same architecture, sizes, batch and losses as `sf-rssm`'s `single_scale` variant (DreamerV3 2023 "small"
layout): conv encoder depth x [1, 2, 4, 8] with channel LayerNorm, LayerNorm GRU with fused gates, categorical
prior and posterior with 1% unimix and straight-through samples, transposed-conv decoder, two-hot reward and
Bernoulli continue heads, KL balancing with free bits, Adam with global-norm clipping. Prints one JSON object.

    .venv/bin/python benchmarks/torch_world_model.py --deter 128 --hidden 128 --stoch 16 --classes 16 --depth 8

`--profile` prints instead the ops of one update by their own CPU time (torch.profiler): sf-rssm's update runs the
same libtorch ops, so the table says where its time goes too.
"""
import argparse
import json
import time

import torch
import torch.nn.functional as F
from torch import nn


class NormLinear(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.linear, self.norm = nn.Linear(i, o, bias=False), nn.LayerNorm(o, eps=1e-3)

    def forward(self, x):
        return F.silu(self.norm(self.linear(x)))


def mlp(i, units, layers, o):
    blocks = [NormLinear(i if n == 0 else units, units) for n in range(layers)]
    return nn.Sequential(*blocks, nn.Linear(units if layers else i, o))


class ChannelNorm(nn.LayerNorm):
    def forward(self, x):
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class WorldModel(nn.Module):
    def __init__(self, a):
        super().__init__()
        d, self.a = a.depth, a
        chans = [3, d, 2 * d, 4 * d, 8 * d]
        self.enc = nn.ModuleList([nn.Sequential(nn.Conv2d(chans[i], chans[i + 1], 4, 2, 1, bias=False),
                                                ChannelNorm(chans[i + 1], eps=1e-3), nn.SiLU()) for i in range(4)])
        embed = 8 * d * (a.image // 16) ** 2
        sc = a.stoch * a.classes
        self.inp = NormLinear(sc + 2, a.hidden)
        self.gru_linear = nn.Linear(a.deter + a.hidden, 3 * a.deter, bias=False)
        self.gru_norm = nn.LayerNorm(3 * a.deter, eps=1e-3)
        self.prior = mlp(a.deter, a.hidden, 1, sc)
        self.post = mlp(a.deter + embed, a.hidden, 1, sc)
        self.init = nn.Parameter(torch.zeros(a.deter))
        feat = a.deter + sc
        self.dec_in = nn.Linear(feat, (a.image // 16) ** 2 * 8 * d)
        dchans = [8 * d, 4 * d, 2 * d, d, 3]
        self.dec = nn.ModuleList()
        for i in range(4):
            last = i == 3
            layers = [nn.ConvTranspose2d(dchans[i], dchans[i + 1], 4, 2, 1, bias=last)]
            if not last:
                layers += [ChannelNorm(dchans[i + 1], eps=1e-3), nn.SiLU()]
            self.dec.append(nn.Sequential(*layers))
        self.reward = mlp(feat, a.hidden, a.head_layers, a.bins)
        nn.init.zeros_(self.reward[-1].weight)
        nn.init.zeros_(self.reward[-1].bias)
        self.cont = mlp(feat, a.hidden, a.head_layers, 1)
        self.register_buffer("bins", torch.linspace(-20, 20, a.bins))

    def dist(self, logits):
        probs = 0.99 * logits.view(*logits.shape[:-1], self.a.stoch, self.a.classes).softmax(-1) + 0.01 / self.a.classes
        return probs.log()

    def sample(self, logp):
        probs = logp.exp()
        idx = torch.multinomial(probs.detach().reshape(-1, self.a.classes), 1).squeeze(-1)
        onehot = F.one_hot(idx, self.a.classes).float().view_as(probs)
        return (onehot + probs - probs.detach()).flatten(-2)

    def initial(self, b):
        h = torch.tanh(self.init).expand(b, -1)
        logp = self.dist(self.prior(h))
        z = F.one_hot(logp.argmax(-1), self.a.classes).float().flatten(-2)
        return h, z

    def gru(self, h, z, act):
        x = self.inp(torch.cat([z, act], -1))
        reset, cand, update = self.gru_norm(self.gru_linear(torch.cat([h, x], -1))).chunk(3, -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1)
        return update * cand + (1 - update) * h

    def loss(self, images, actions, rewards, is_first, is_terminal):
        b, t = images.shape[:2]
        x = images.flatten(0, 1).permute(0, 3, 1, 2).float() / 255 - 0.5
        for layer in self.enc:
            x = layer(x)
        embed = x.flatten(1).view(b, t, -1)
        h0, z0 = self.initial(b)
        h, z = h0, z0
        prev = torch.zeros(b, 2)
        hs, zs, priors, posts = [], [], [], []
        for i in range(t):
            keep = (~is_first[:, i]).float().unsqueeze(-1)
            h, z = keep * h + (1 - keep) * h0, keep * z + (1 - keep) * z0
            act = (prev if i else torch.zeros(b, 2)) * keep
            act = act / act.abs().clamp_min(1).detach()
            h = self.gru(h, z, act)
            prior = self.dist(self.prior(h))
            post = self.dist(self.post(torch.cat([h, embed[:, i]], -1)))
            z = self.sample(post)
            hs.append(h), zs.append(z), priors.append(prior), posts.append(post)
            prev = actions[:, i]
        feat = torch.cat([torch.stack(hs, 1), torch.stack(zs, 1)], -1).flatten(0, 1)
        prior, post = torch.stack(priors, 1), torch.stack(posts, 1)
        y = self.dec_in(feat).view(b * t, -1, self.a.image // 16, self.a.image // 16)
        for layer in self.dec:
            y = layer(y)
        pred = y.permute(0, 2, 3, 1) + 0.5
        target = images.flatten(0, 1).float() / 255
        image = (pred - target).square().sum((1, 2, 3)).mean()
        sym = torch.sign(rewards) * torch.log1p(rewards.abs())
        sym = sym.flatten().clamp(-20, 20)
        below = ((sym.unsqueeze(-1) >= self.bins).long().sum(-1) - 1).clamp(0, self.a.bins - 2)
        lo, hi = self.bins[below], self.bins[below + 1]
        w_hi = ((sym - lo) / (hi - lo)).clamp(0, 1)
        twohot = torch.zeros(sym.shape[0], self.a.bins)
        twohot.scatter_add_(1, below.unsqueeze(-1), (1 - w_hi).unsqueeze(-1))
        twohot.scatter_add_(1, (below + 1).unsqueeze(-1), w_hi.unsqueeze(-1))
        reward = -(twohot * self.reward(feat).log_softmax(-1)).sum(-1).mean()
        cont = F.binary_cross_entropy_with_logits(self.cont(feat).squeeze(-1), (~is_terminal).float().flatten())
        def kl(p, q):
            return (p.exp() * (p - q)).sum((-1, -2))

        dyn = kl(post.detach(), prior).clamp_min(1.0).mean()
        rep = kl(post, prior.detach()).clamp_min(1.0).mean()
        return image + reward + cont + 0.5 * dyn + 0.1 * rep


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, default in [("deter", 128), ("hidden", 128), ("stoch", 16), ("classes", 16), ("depth", 8),
                          ("head_layers", 1), ("bins", 255), ("batch", 8), ("length", 32), ("image", 64),
                          ("updates", 5)]:
        p.add_argument(f"--{name.replace('_', '-')}", type=int, default=default)
    p.add_argument("--profile", action="store_true")
    a = p.parse_args()
    torch.manual_seed(0)
    model = WorldModel(a)
    opt = torch.optim.Adam(model.parameters(), lr=3e-4, eps=1e-8)
    images = torch.randint(0, 256, (a.batch, a.length, a.image, a.image, 3), dtype=torch.uint8)
    actions = torch.rand(a.batch, a.length, 2) * 2 - 1
    rewards = torch.rand(a.batch, a.length)
    is_first = torch.zeros(a.batch, a.length, dtype=torch.bool)
    is_first[:, 0] = True
    is_terminal = torch.zeros(a.batch, a.length, dtype=torch.bool)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = model.loss(images, actions, rewards, is_first, is_terminal)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1000.0)
        opt.step()

    step()
    if a.profile:
        with torch.profiler.profile() as prof:
            step()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))
        return
    start = time.perf_counter()
    for _ in range(a.updates):
        step()
    seconds = time.perf_counter() - start
    print(json.dumps({"updates": a.updates, "seconds": seconds, "updates_per_s": a.updates / seconds,
                      "parameters": sum(p.numel() for p in model.parameters()), "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
