"""The local process pool of ``batch --jobs N`` (bayesbrdf.batch.executors.LocalPool)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

PARENT = """
import time
from bayesbrdf.batch.executors import LocalPool

def pid_then_sleep():
    import os, time
    print(os.getpid(), flush=True)
    time.sleep(120)

if __name__ == "__main__":
    pool = LocalPool(1)
    future = pool.submit(pid_then_sleep)
    time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is gone for our purpose
        return f.read().split(") ", 1)[1][0] != "Z"


def test_workers_end_when_the_batch_process_is_killed(tmp_path: Path):
    """SIGKILL of the process that owns the pool: its worker must not go on computing."""
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())  # the task runs in the worker
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(worker), "the pool worker outlived its killed parent"
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()
