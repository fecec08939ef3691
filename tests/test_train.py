"""`sf-rssm train` on bags recorded by the real bridge and node: the loss falls, resume is exact, every ablation
preset trains, bad checkpoints and configs are clear errors."""
import json
import os
import random
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sim_bridge.launch import NODE_BIN

ABLATIONS = ["full", "no_slow", "no_residual", "no_cross", "no_curiosity", "single_scale", "fast_fast"]


def train(*args, timeout=300, env=None):
    return subprocess.run([NODE_BIN, "train", *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env=env)


def metrics(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_debug_preset_lowers_the_world_model_loss_and_writes_its_run(fixture_run, tmp_path):
    out, _ = fixture_run
    run = tmp_path / "run"
    proc = train("--bags", out / "bags", "--configs", "debug", "--set", "train.steps=60", "--out", run)
    assert proc.returncode == 0, proc.stderr
    rows = metrics(run)
    first, last = rows[0], rows[-1]
    assert last["step"] == 60
    assert last["loss"] < 0.6 * first["loss"], (first["loss"], last["loss"])
    assert last["image"] < 0.6 * first["image"]
    for name in ("config.yaml", "model.safetensors", "optimizer.safetensors", "progress.json", "losses.png",
                 "checkpoints/model_0000060.safetensors"):
        assert (run / name).is_file(), name
    assert (run / "losses.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((run / "progress.json").read_text())["step"] == 60


def test_resume_continues_the_step_count_and_matches_an_uninterrupted_run(fixture_run, tmp_path):
    out, _ = fixture_run
    straight, split = tmp_path / "straight", tmp_path / "split"
    # A fixed thread count: libtorch's reductions may add in another order with another count.
    for steps, run in ((30, straight), (15, split)):
        proc = train("--bags", out / "bags", "--configs", "debug", "--set", f"train.steps={steps}", "--out", run,
                     "--threads", "1")
        assert proc.returncode == 0, proc.stderr
    proc = train("--bags", out / "bags", "--set", "train.steps=30", "--resume", split, "--threads", "1")
    assert proc.returncode == 0, proc.stderr
    assert "resuming at step 15" in proc.stderr
    assert [r["step"] for r in metrics(split)] == [5, 10, 15, 20, 25, 30]
    assert (split / "model.safetensors").read_bytes() == (straight / "model.safetensors").read_bytes()
    assert (split / "optimizer.safetensors").read_bytes() == (straight / "optimizer.safetensors").read_bytes()


def whole_safetensors(path):
    """Whether `path` is a complete safetensors file: its header parses and its tensors end where the file does."""
    data = path.read_bytes()
    if len(data) < 8:
        return False
    (size,) = struct.unpack("<Q", data[:8])
    try:
        header = json.loads(data[8:8 + size])
    except ValueError:
        return False
    ends = [t["data_offsets"][1] for name, t in header.items() if name != "__metadata__"]
    return bool(ends) and 8 + size + max(ends) == len(data)


def optimizer_step(path):
    """The step count an optimiser state file holds (its int64 scalar `step`)."""
    data = path.read_bytes()
    (size,) = struct.unpack("<Q", data[:8])
    begin, _ = json.loads(data[8:8 + size])["step"]["data_offsets"]
    return struct.unpack("<q", data[8 + size + begin:8 + size + begin + 8])[0]


def progress_step(run):
    """The committed step of a run folder; None before its first save."""
    try:
        return json.loads((run / "progress.json").read_text())["step"]
    except FileNotFoundError:
        return None


def unsettled(run):
    """Whether a save is under way or was cut off: a pending or temporary file in the run or its checkpoints."""
    return any(p.name.startswith(".") for folder in (run, run / "checkpoints") if folder.is_dir()
               for p in folder.iterdir())


def stopped(pid):
    """Whether every thread of the process is stopped (SIGSTOP has landed)."""
    try:
        return all((task / "stat").read_text().rsplit(")", 1)[1].split()[0] in "tT"
                   for task in Path(f"/proc/{pid}/task").iterdir())
    except FileNotFoundError:  # a thread, or the process, has just ended
        return False


def kill_inside_a_save(proc, run, timeout=120):
    """SIGKILLs the trainer while one of its saves has files pending. It is stopped (SIGSTOP) as soon as a pending
    file shows, and killed only if the files are still there once it stands still, so the kill lands inside the
    save however quickly the machine runs it; otherwise it goes on to its next save. False if it ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if unsettled(run):
            proc.send_signal(signal.SIGSTOP)
            while not stopped(proc.pid):
                if proc.poll() is not None:
                    return False
                time.sleep(0.001)
            if unsettled(run):
                proc.send_signal(signal.SIGKILL)
                return True
            proc.send_signal(signal.SIGCONT)
        time.sleep(0.001)
    return False


def test_a_trainer_killed_at_any_moment_leaves_a_whole_checkpoint_that_resumes(fixture_run, tmp_path):
    """SIGKILL at random moments of a run that saves after every update, and, every other kill, inside a save,
    until three kills have landed inside one: every weights file in place is whole at every moment (a reader polls
    them throughout); after each kill the committed checkpoint (progress.json's step; a file of it not yet renamed
    into place is read where it waits, as the node's reload does) is one step's: the weights equal that step's
    snapshot and the optimiser is at that step; --resume continues from it, and the last one completes the run."""
    out, _ = fixture_run
    run = tmp_path / "run"
    base = ["--bags", out / "bags", "--set", "train.steps=150", "--set", "train.checkpoint_every=1", "--threads", "1"]
    torn, done = [], threading.Event()

    def read_continuously():
        while not done.is_set():
            for path in [*run.glob("*.safetensors"), *run.glob("checkpoints/*.safetensors")]:
                if path.name.startswith("."):
                    continue  # a pending file, still being written
                try:
                    if not whole_safetensors(path):
                        torn.append(path.name)
                except FileNotFoundError:
                    pass  # renamed over between listing and reading

    def committed(name, step):
        pending = run / Path(name).parent / f".pending-{step}-{Path(name).name}"
        return pending if pending.exists() else run / name

    reader = threading.Thread(target=read_continuously, daemon=True)
    reader.start()
    rng, steps, inside_a_save = random.Random(3), [], 0
    try:
        # Random moments land inside a save rarely, and more rarely under load (a CI run: 2 of 40): every other
        # kill waits for one.
        for kill in range(6):
            args = [*base, "--resume", run] if kill else [*base, "--configs", "debug", "--out", run]
            proc = subprocess.Popen([NODE_BIN, "train", *map(str, args)], stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True)
            # Killed while it trains: after its first save here (so the last kill's files are settled), at a random
            # moment of the next few updates or inside one of their saves.
            deadline = time.monotonic() + 120
            while progress_step(run) == (steps[-1] if steps else None) and time.monotonic() < deadline \
                    and proc.poll() is None:
                time.sleep(0.005)
            if kill % 2:
                assert kill_inside_a_save(proc, run), "the run ended before a save could be caught"
            else:
                time.sleep(rng.uniform(0.0, 0.3))
                proc.send_signal(signal.SIGKILL)
            stderr = proc.communicate()[1]
            assert proc.returncode == -signal.SIGKILL, f"the run ended before its kill: {stderr[-2000:]}"
            assert kill == 0 or "resuming at step" in stderr, stderr[-2000:]
            inside_a_save += any(p.name.startswith(".") for p in run.rglob("*"))
            step = progress_step(run)
            steps.append(step)
            model = committed("model.safetensors", step).read_bytes()
            assert model == committed(f"checkpoints/model_{step:07}.safetensors", step).read_bytes(), step
            assert optimizer_step(committed("optimizer.safetensors", step)) == step
            if inside_a_save == 3:
                break
        proc = train(*base, "--resume", run)
    finally:
        done.set()
        reader.join()
    assert inside_a_save == 3, f"only {inside_a_save} of {len(steps)} kills landed inside a save"
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not torn, f"torn files seen in place: {sorted(set(torn))}"
    assert steps == sorted(steps) and steps[-1] < 150, steps
    assert json.loads((run / "progress.json").read_text())["step"] == 150
    assert not [p.name for p in run.rglob(".*")], "the last save left no pending or temporary file"


# dynamics: the actor learns by backpropagating through the imagined dynamics (and the critic's values).
@pytest.mark.parametrize("preset", [*ABLATIONS, "dynamics"])
def test_every_ablation_preset_trains(fixture_run, tmp_path, preset):
    out, _ = fixture_run
    proc = train("--bags", out / "bags", "--configs", f"debug,{preset}", "--set", "train.steps=3",
                 "--set", "train.log_every=1", "--out", tmp_path / preset)
    assert proc.returncode == 0, proc.stderr
    rows = metrics(tmp_path / preset)
    assert len(rows) == 3 and all(r["loss"] == r["loss"] for r in rows)
    has_slow = preset not in ("no_slow", "single_scale")
    assert ("cross" in rows[0]) == has_slow, rows[0]


def test_bad_configs_runs_and_checkpoints_are_clear_errors(fixture_run, tmp_path):
    out, _ = fixture_run
    proc = train("--bags", out / "bags", "--configs", "debug,huge", "--out", tmp_path / "a")
    assert proc.returncode == 1 and 'unknown config "huge"' in proc.stderr
    proc = train("--bags", out / "bags", "--configs", "debug", "--set", "model.layers=3", "--out", tmp_path / "b")
    assert proc.returncode == 1 and "unknown field `layers`" in proc.stderr
    run = tmp_path / "c"
    assert train("--bags", out / "bags", "--configs", "debug", "--set", "train.steps=5", "--out", run).returncode == 0
    proc = train("--bags", out / "bags", "--configs", "debug", "--out", run)
    assert proc.returncode == 1 and "already holds a run" in proc.stderr
    (run / "model.safetensors").write_bytes(b"truncated")
    proc = train("--bags", out / "bags", "--set", "train.steps=10", "--resume", run)
    assert proc.returncode == 1 and "not a safetensors checkpoint" in proc.stderr
    assert "panicked" not in proc.stderr
    proc = train("--bags", tmp_path / "nowhere", "--configs", "debug", "--out", tmp_path / "d")
    assert proc.returncode == 1 and "nowhere: no such file or folder" in proc.stderr


def test_eval_wm_reports_openloop_errors_and_draws_the_strip(fixture_run, tmp_path):
    out, _ = fixture_run
    run = tmp_path / "run"
    assert train("--bags", out / "bags", "--configs", "debug", "--set", "train.steps=10", "--out", run).returncode == 0
    proc = subprocess.run([NODE_BIN, "eval-wm", "--checkpoint", run, "--bags", out / "bags", "--context", "5",
                           "--horizon", "50", "--windows", "4"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((run / "eval" / "eval.json").read_text())
    assert report["windows"] == 4 and report["model"] == "run@10"
    horizons = [h for h, _ in report["image_mse"]]
    assert horizons == [1, 5, 15, 50]
    assert all(0 < mse < 1 for _, mse in report["image_mse"]) and report["kl_prior_posterior"] > 0
    assert "image MSE h=50" in proc.stdout
    # The steering probe: -1, 0 and +1 over 5 steps, the bicycle turning left for +1 at the recorded speeds.
    response = {row["steer"]: row for row in report["steer_response"]}
    assert sorted(response) == [-1.0, 0.0, 1.0] and all(row["steps"] == 5 for row in response.values())
    left, straight, right = (response[s]["bicycle_heading_change"] for s in (1.0, 0.0, -1.0))
    assert straight == 0 and left > 0.05 and right == pytest.approx(-left)
    assert all(0 <= row["imagined_continuation"] <= 1 for row in response.values())
    assert all(row["imagined_heading_change"] is None for row in response.values())  # debug: no measurements
    assert "kinematic bicycle's" in proc.stdout
    # The ending foresight: the scripted fixture's episodes all reach the step limit, so only windows that end
    # inside an episode are there to probe, 5 imagined steps to their ends.
    (inside,) = report["ending_foresight"]
    assert inside["ending"] == "continues" and inside["windows"] == 4 and inside["steps"] == 5, inside
    assert all(0 <= inside[k] <= 1 for k in ("observed_continuation", "imagined_continuation", "braking_continuation"))
    assert inside["speed"] > 1 and "Ending foresight" in proc.stdout
    # No contact with the car ahead inside the scripted fixture's episodes, and no reconstruction by a model that
    # does not read the radar.
    assert inside["recorded_contact"] == 0 and inside["reconstructed_contact"] is None, inside
    # The actor's rollout over the horizon: the scripted fixture drives at speed and earns reward, the untrained
    # actor's commands are in range, and a model without measurements reconstructs no speed.
    rollout = report["actor_rollout"]
    assert rollout["steps"] == 50 and rollout["recorded_speed"] > 5 and rollout["recorded_reward"] > 0, rollout
    assert all(-1 <= rollout[k] <= 1 for k in ("recorded_throttle", "observed_throttle", "imagined_throttle"))
    assert rollout["imagined_speed"] is None and 0 <= rollout["imagined_continuation"] <= 1, rollout
    assert "The actor's rollout over 50 steps" in proc.stdout
    # The imitation: every step of the 4 windows of 55 has a cloning target (the scripted demonstrator's bags), the
    # actor's command set beside it per axis.
    imitation = report["imitation"]
    assert imitation["steps"] == 4 * 55, imitation
    for key in ("target_correlation", "executed_correlation"):
        assert len(imitation[key]) == 2 and all(-1 <= c <= 1 for c in imitation[key]), imitation
    assert all(r2 <= 1 for r2 in imitation["target_r2"]) and all(-1 <= m <= 1 for m in imitation["actor_mean"])
    assert "Imitation over 220 labelled steps" in proc.stdout
    assert 0 < report["reconstruction_mse"] < 1 and "reconstruction MSE" in proc.stdout
    # The measurement probes need 4 episodes of 32 steps for their nested split: the fixture's 200 steps hold 3.
    assert report["probes"] == [] and "Measurement probes" not in proc.stdout
    # The strip: 10 columns of frames, three rows (real, the posterior's reconstruction, the open-loop prediction),
    # each frame framed by 2 white pixels.
    png = (run / "eval" / "openloop.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    side = (width - 2) // 10 - 2
    assert width == 10 * (side + 2) + 2 and height == 3 * (side + 2) + 2, (width, height)
    # 80-step episodes hold no window of 5 + 100 steps: a clear error, not a crash.
    proc = subprocess.run([NODE_BIN, "eval-wm", "--checkpoint", run, "--bags", out / "bags", "--horizon", "100"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "no episode in the bags is 105 steps long" in proc.stderr


def test_a_world_model_only_run_resumes_with_behaviour_switched_on(fixture_run, tmp_path):
    out, _ = fixture_run
    run = tmp_path / "pretrained"
    proc = train("--bags", out / "bags", "--configs", "debug", "--set", "behavior.enabled=false",
                 "--set", "train.steps=10", "--out", run)
    assert proc.returncode == 0, proc.stderr
    assert not any("actor_loss" in r for r in metrics(run))
    proc = subprocess.run([NODE_BIN, "eval-wm", "--checkpoint", run, "--bags", out / "bags", "--horizon", "5",
                           "--windows", "2", "--out", tmp_path / "eval"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert report["actor_rollout"] is None and report["imitation"] is None, "no actor to roll out or score"
    proc = train("--bags", out / "bags", "--set", "behavior.enabled=true", "--set", "train.steps=20", "--resume", run)
    assert proc.returncode == 0, proc.stderr
    assert "no actor or critic yet: behaviour learning starts from scratch" in proc.stderr
    assert all("actor_loss" in r for r in metrics(run) if r["step"] > 10)
    # Resumed once more, the actor and its optimiser now come from the run.
    proc = train("--bags", out / "bags", "--set", "train.steps=25", "--resume", run)
    assert proc.returncode == 0 and "from scratch" not in proc.stderr, proc.stderr


def test_a_train_ratio_sets_the_update_count_and_bags_of_another_steering_range_are_refused(fixture_run, tmp_path):
    out, _ = fixture_run
    # Debug batches are 4 x 16 = 64 replayed steps: a ratio of 2 over about 200 steps is ceil(400 / 64) = 7 updates.
    run = tmp_path / "ratio"
    proc = subprocess.run([NODE_BIN, "train", "--bags", out / "bags", "--configs", "debug", "--train-ratio", "2",
                           "--set", "train.log_every=1", "--out", run], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    steps = json.loads((run / "progress.json").read_text())["env_steps"]
    assert json.loads((run / "progress.json").read_text())["step"] == -(-2 * steps // 64)
    proc = train("--bags", out / "bags", "--configs", "debug", "--set", "action.max_steer=0.3", "--out", tmp_path / "x")
    assert proc.returncode == 1, proc.stderr
    assert "recorded with a steering range of 0.1 rad, the run uses 0.3" in proc.stderr, proc.stderr


def test_training_takes_one_thread_per_core_the_other_processes_leave_free(fixture_run, tmp_path):
    """Two spinning OpenMP threads beside a busy core train five times slower than one (BENCHMARKS.md
    `contention`): with a process spinning beside it the trainer drops to one thread; --threads fixes the count."""
    out, _ = fixture_run
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "GOMP_"))}
    cores = len(os.sched_getaffinity(0))

    def run(name, *args):
        run = tmp_path / name
        proc = train("--bags", out / "bags", "--configs", "debug", "--set", "train.steps=30", "--set",
                     "train.log_every=1", "--out", run, *args, env=clean)
        assert proc.returncode == 0, proc.stderr
        return proc.stderr, metrics(run)

    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        stderr, rows = run("busy")
    finally:
        hog.kill()
        hog.wait()
    if cores > 1:
        assert "by the load" in stderr
        assert rows[-1]["threads"] <= cores - 1, [r["threads"] for r in rows]
    stderr, rows = run("fixed", "--threads", "1")
    assert "1 intra-op thread;" in stderr and "threads" not in rows[-1]
    proc = train("--bags", out / "bags", "--configs", "debug", "--threads", "0", "--out", tmp_path / "zero")
    assert proc.returncode == 2 and "--threads" in proc.stderr
