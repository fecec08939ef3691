"""What the benchmarks share: writing one benchmark's section of BENCHMARKS.md, between markers, so reruns replace
their own results, and the evaluation seeds of an `sf-rssm campaign`, which baselines must drive too."""
import os
import platform
import re
import subprocess
from datetime import UTC, datetime
from pathlib import Path

# SF_RSSM_BENCHMARKS points a smoke run of a benchmark at another file, so BENCHMARKS.md only gets real runs.
BENCHMARKS = Path(os.environ.get("SF_RSSM_BENCHMARKS", Path(__file__).resolve().parents[1] / "BENCHMARKS.md"))
HEADER = "# Benchmarks\n\nEach section is written by the command it names; rerun it to refresh the numbers.\n"

# campaign.rs: SEEDS_PER_CAMPAIGN, the block of bridge seeds each campaign seed owns.
SEEDS_PER_CAMPAIGN = 10_000


def campaign_eval_seed(eval_base, seed, round_):
    """The first bridge seed a campaign's round evaluates on (campaign.rs: bridge_seeds)."""
    return eval_base + SEEDS_PER_CAMPAIGN * seed + 100 * round_


def machine():
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip()
    return f"{cpu}, {cores} cores, {platform.system()} {platform.machine()}"


def write_section(name, command, body, figures):
    """Replaces section `name`; `figures` become `figure NAME = VALUE` lines a script can read."""
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"<!-- {name}:start -->", f"## {name}", "", f"Command: `{command}`  ",
             f"Machine: {machine()}; {stamp}.", "", body.rstrip(), ""]
    lines += [f"figure {k} = {v}" for k, v in figures.items()]
    lines += [f"<!-- {name}:end -->"]
    section = "\n".join(lines)
    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else HEADER
    pattern = re.compile(rf"<!-- {re.escape(name)}:start -->.*?<!-- {re.escape(name)}:end -->", re.S)
    text = pattern.sub(lambda _: section, text) if pattern.search(text) else text.rstrip() + "\n\n" + section + "\n"
    BENCHMARKS.write_text(text)
    print(section)
