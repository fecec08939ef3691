"""Machine-wide claims on numbered resources (ROS domains, CPUs): an flock on a file per number, held until
released or until the claiming process exits, so processes that never talk to each other never take the same one."""
import fcntl
import tempfile
from pathlib import Path

CLAIMS_DIR = Path(tempfile.gettempdir())


class Claims:
    """The numbers of one kind (`kind` names the folder of lock files) that this process holds."""

    def __init__(self, kind):
        self.folder = CLAIMS_DIR / kind
        self._held = {}

    def claim(self, candidates):
        """The first of `candidates` that no process on this machine holds, now held by this one; None if all are."""
        self.folder.mkdir(exist_ok=True)
        for number in candidates:
            if number in self._held:
                continue
            lock = open(self.folder / f"{number}.lock", "w")
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                lock.close()
                continue
            self._held[number] = lock
            return number
        return None

    def release(self, number):
        lock = self._held.pop(number, None)
        if lock:
            lock.close()
