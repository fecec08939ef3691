"""Times NM512/dreamerv3-torch's own training update on synthetic batches; run by benchmarks/update_speed.py.

    .venv/bin/python benchmarks/nm512_update.py --repo DIR [--updates 5] [--actor-grad reinforce] [--flops]

DIR is a checkout of https://github.com/NM512/dreamerv3-torch at commit 6ef8646. One update is what its
`Dreamer._train` does per step: `WorldModel._train` on a batch, then `ImagBehavior._train` from its posterior
states with the reward head as the objective. The sizes are the ones of `update_speed.SIZES` (its "small" model as
the issue measures it); the batch is random, is_first at each sequence's first step. Prints one JSON object; with
`--flops`, also the matmul and convolution FLOPs of one update counted by torch's FlopCounterMode.
"""
import argparse
import importlib
import json
import re
import sys
import time
import types
from pathlib import Path

import numpy as np
import torch
import yaml

SIZES = dict(deter=256, hidden=256, stoch=32, classes=16, depth=16, head_layers=2, batch=16, length=64, image=64,
             horizon=15, bins=255)


def yaml12_numbers(value):
    """dreamer.py reads configs.yaml with ruamel (YAML 1.2), where `1e-4` is a float; PyYAML keeps it a string."""
    if isinstance(value, dict):
        return {k: yaml12_numbers(v) for k, v in value.items()}
    if isinstance(value, str) and re.fullmatch(r"[-+]?\d+(\.\d*)?[eE][-+]?\d+", value):
        return float(value)
    return value


def load_config(repo, actor_grad):
    raw = yaml12_numbers(yaml.safe_load((repo / "configs.yaml").read_text())["defaults"])
    config = types.SimpleNamespace(**raw)
    s = SIZES
    config.device, config.compile, config.num_actions = "cpu", False, 2
    config.dyn_deter, config.dyn_hidden, config.dyn_stoch, config.dyn_discrete = (
        s["deter"], s["hidden"], s["stoch"], s["classes"])
    config.units = s["hidden"]
    config.encoder = dict(config.encoder, cnn_depth=s["depth"])
    config.decoder = dict(config.decoder, cnn_depth=s["depth"])
    for head in ("actor", "critic", "reward_head", "cont_head"):
        setattr(config, head, dict(getattr(config, head), layers=s["head_layers"]))
    config.batch_size, config.batch_length, config.imag_horizon = s["batch"], s["length"], s["horizon"]
    config.imag_gradient = actor_grad
    return config


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repo", type=Path, required=True)
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--actor-grad", choices=["reinforce", "dynamics"], default="reinforce")
    parser.add_argument("--flops", action="store_true")
    args = parser.parse_args()
    sys.path.insert(0, str(args.repo))
    try:  # tools.py imports tensorboard for its logger, unused here
        importlib.import_module("torch.utils.tensorboard")
    except ImportError:
        sys.modules["torch.utils.tensorboard"] = types.SimpleNamespace(SummaryWriter=None)
    import models

    torch.manual_seed(0)
    config = load_config(args.repo, args.actor_grad)
    s = SIZES
    obs_space = types.SimpleNamespace(spaces={"image": types.SimpleNamespace(shape=(s["image"], s["image"], 3))})
    world_model = models.WorldModel(obs_space, None, 0, config)
    behavior = models.ImagBehavior(config, world_model)
    rng = np.random.default_rng(0)
    b, t = s["batch"], s["length"]
    is_first = np.zeros((b, t), np.float32)
    is_first[:, 0] = 1
    data = dict(image=rng.integers(0, 256, (b, t, s["image"], s["image"], 3)).astype(np.float32),
                action=rng.uniform(-1, 1, (b, t, 2)).astype(np.float32),
                reward=rng.uniform(0, 1, (b, t)).astype(np.float32),
                is_first=is_first, is_terminal=np.zeros((b, t), np.float32))

    def objective(features, state, action):
        return world_model.heads["reward"](world_model.dynamics.get_feat(state)).mode()

    def update():
        post, _, _ = world_model._train(data)
        behavior._train(post, objective)

    # ImagBehavior holds the world model as a submodule: count each parameter once.
    unique = {id(p): p for p in [*world_model.parameters(), *behavior.parameters()]}
    parameters = sum(p.numel() for p in unique.values())
    update()  # warm-up
    flops = None
    if args.flops:
        from torch.utils.flop_counter import FlopCounterMode
        counter = FlopCounterMode(display=False)
        with counter:
            update()
        flops = counter.get_total_flops()
    start = time.perf_counter()
    for _ in range(args.updates):
        update()
    seconds = time.perf_counter() - start
    print(json.dumps(dict(updates=args.updates, seconds=seconds, seconds_per_update=seconds / args.updates,
                          parameters=parameters, threads=torch.get_num_threads(), flops=flops)))


if __name__ == "__main__":
    main()
