"""Learned nodes for the benchmarks that measure what does not depend on how well the model drives (latency,
memory, a viewer's cost): models trained for two updates on 300 recorded fixture steps."""
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import make_fixture_bags  # noqa: E402
from sim_bridge.launch import NODE_BIN  # noqa: E402


def briefly_trained(tmp, configs):
    """Records the fixture bags into `tmp/data`, then trains `{name: configs}` (e.g. {"model": "cpu"}) into
    `tmp/name` each; returns {name: run folder}."""
    tmp = Path(tmp)
    make_fixture_bags.make(tmp / "data", steps=300, episode_steps=150, seed=0)
    runs = {}
    for name, presets in configs.items():
        runs[name] = tmp / name
        subprocess.run([NODE_BIN, "train", "--bags", tmp / "data" / "bags", "--configs", presets, "--set",
                        "train.steps=2", "--out", runs[name]], check=True, capture_output=True)
    return runs
