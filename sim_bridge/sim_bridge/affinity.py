"""The simulator's thread on a CPU of its own, the process's other threads (Fast DDS's) on the rest.

In lockstep the bridge's one Python thread runs the simulator, then sleeps in the wait for the command; the wake-up
comes from a Fast DDS thread, and left to itself the scheduler often resumes the simulator on whichever CPU that
thread ran on, with caches cold for highway-env's step. Pinned, the simulator's step took 11.1 ms against 13.2 in
the same lockstep run order (benchmarks/lockstep.py, 2-core AMD EPYC). Each bridge claims its CPU machine-wide, so
two bridges on one machine (collectors) never share one.
"""
import os
import threading
from contextlib import contextmanager

from .claims import Claims
from .config import ConfigError

CPU_CLAIMS = Claims("sf-rssm-sim-cpus")


def _thread_ids():
    return [int(tid) for tid in os.listdir("/proc/self/task")]


def _set_affinity(tid, cpus):
    try:
        os.sched_setaffinity(tid, cpus)
    except ProcessLookupError:
        pass  # the thread ended meanwhile


@contextmanager
def simulator_cpu(setting):
    """Pins the calling thread to one CPU for the block and yields it (None: left to the scheduler). `setting`:
    "auto" (a CPU no other bridge on this machine holds, when this process may use two or more), "off", or a CPU
    number. Every thread's own mask is put back at the end."""
    allowed = os.sched_getaffinity(0)
    if setting == "off" or len(allowed) < 2:
        yield None
        return
    if setting == "auto":
        cpu = CPU_CLAIMS.claim(sorted(allowed))
    elif int(setting) in allowed:
        cpu = int(setting)
    else:
        raise ConfigError(f"pin_cpu {setting}: this process may run on CPUs {sorted(allowed)} only")
    if cpu is None:
        yield None  # every CPU already has a bridge's simulator
        return
    original = {tid: os.sched_getaffinity(tid) for tid in _thread_ids()}
    simulator = threading.get_native_id()
    for tid in original:
        _set_affinity(tid, {cpu} if tid == simulator else allowed - {cpu})
    try:
        yield cpu
    finally:
        for tid in _thread_ids():
            _set_affinity(tid, original.get(tid, allowed))
        CPU_CLAIMS.release(cpu)
