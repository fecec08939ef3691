"""The bridge's YAML configs, fuzzed: each shipped config (configs/bridge/*.yaml), mutated the way
msgs/tests/mutation mutates bytes (bit flips, random bytes, cuts, insertions, repeated slices, digits of numbers
changed or lengthened), must load into a validated BridgeConfig or fail with a ConfigError naming the problem,
never with another exception. SF_RSSM_FUZZ_SCALE multiplies the mutations, as for the Rust fuzz targets."""
import os
import random
from pathlib import Path

import pytest
from sim_bridge.__main__ import config_from_args, parse_args
from sim_bridge.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs" / "bridge").glob("*.yaml"))
EXECS = 400 * int(os.environ.get("SF_RSSM_FUZZ_SCALE", "1"))


def mutate(rng, seed):
    data = bytearray(seed)
    for _ in range(rng.randint(1, 4)):
        at = rng.randint(0, len(data))
        byte = min(at, len(data) - 1)
        op = rng.randrange(6)
        if op == 0 and data:
            data[byte] ^= 1 << rng.randrange(8)
        elif op == 1 and data:
            data[byte] = rng.randrange(256)
        elif op == 2:
            del data[at:]
        elif op == 3:
            data[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 4 and data and chr(data[byte]).isdigit():
            data[byte:byte + 1] = "".join(str(rng.randrange(10)) for _ in range(rng.randint(1, 9))).encode()
        elif op == 5 and at < len(data):
            length = rng.randint(1, min(64, len(data) - at))
            data[at:at] = data[at:at + length]
    return bytes(data)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_a_mutated_bridge_config_loads_or_is_a_config_error(config, tmp_path):
    assert CONFIGS, "no bridge configs to fuzz"
    rng = random.Random(f"{config.stem}-{os.environ.get('SF_RSSM_FUZZ_SEED', '1')}")
    seed, path = config.read_bytes(), tmp_path / config.name
    accepted = 0
    for execution in range(EXECS):
        path.write_bytes(mutate(rng, seed))
        try:
            config_from_args(parse_args(["--config", str(path)]))
            accepted += 1
        except ConfigError:
            pass
        except Exception as e:  # noqa: BLE001 - any other exception is the finding
            pytest.fail(f"{config.name}, execution {execution}: {type(e).__name__}: {e}\ninput:\n{path.read_bytes()!r}")
    assert 0 < accepted < EXECS, f"{accepted} of {EXECS} mutations loaded: the mutator is idle"
    print(f"fuzz bridge_config_{config.stem}: {EXECS} execs, {accepted} accepted, 0 crashes")


@pytest.mark.parametrize("text", ["backend: sumo\n? null\n", "1: 2\nseed: 3\n", "&anchor : urban-grid\n"])
def test_settings_that_are_not_names_are_a_config_error(text, tmp_path):
    """Found by the long run: a YAML key that is null (or a number) broke the unknown-settings check."""
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="mapping of setting: value"):
        config_from_args(parse_args(["--config", str(path)]))
