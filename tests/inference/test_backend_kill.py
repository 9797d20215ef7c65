"""``fit --backend`` SIGKILLed mid-run and mid-flush: ``--resume`` continues, never restarts.

Real ``bayesbrdf fit`` processes on a cheap synthetic fit with a flush every 5 steps, killed
with SIGKILL (no handler runs), then resumed. The contract (sampling module docstring, DESIGN
§10): a resumed run continues from the last complete chunk in the file, in the same file, and
its final chains are bitwise those of an uninterrupted run; a file the kill left unreadable is
refused in one line with exit code 2. Never a silent restart.

(a) Between flushes: killed at seeded random times while it samples.
(b) During a flush: a ``sitecustomize`` module on the fit's PYTHONPATH holds the process inside
    a chosen flush (after the chunk's chain, log-probabilities, acceptance counts and RNG state
    are handed to HDF5, before the group's ``iteration`` attribute is), and the test kills it
    there, both inside the first ensemble's flush (the second not yet written) and inside the
    second's.
"""

import contextlib
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

BAYESBRDF = str(Path(sys.executable).with_name("bayesbrdf"))
FIT = ["fit", "synthetic:plastic", "--model", "lambert+ggx", "--quick", "--walkers", "26",
       "--ensembles", "2", "--det-prior-weight", "0", "--chunk", "5", "--max-steps", "80",
       "--seed", "3"]  # fmt: skip
N_ENSEMBLES = 2
_STEP = re.compile(r"sampling: step (\d+) of")

HOOK = """
import os, time
_marker = os.environ.get("BB_TEST_FLUSH_MARKER")
if _marker:
    import h5py
    _set = h5py.AttributeManager.__setitem__
    _count = [0]
    def _hooked(self, name, value):
        if name == "iteration":
            _count[0] += 1
            if _count[0] == int(os.environ["BB_TEST_FLUSH_NTH"]):
                open(_marker, "w").close()
                time.sleep(600)  # killed here
        _set(self, name, value)
    h5py.AttributeManager.__setitem__ = _hooked
"""


def _env(**extra) -> dict:
    return {**os.environ, "NUMBA_NUM_THREADS": "1", **extra}


def _chains(path: Path) -> dict[str, np.ndarray]:
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for k in range(N_ENSEMBLES):
            g = f[f"ensemble_{k}"]
            n = int(g.attrs["iteration"])
            out[f"chain_{k}"] = g["chain"][:n]
            out[f"log_prob_{k}"] = g["log_prob"][:n]
            for i in range(5):
                out[f"random_state_{k}_{i}"] = np.asarray(g.attrs[f"random_state_{i}"])
    return out


def _iterations(path: Path) -> list[int] | None:
    """Each ensemble's stored steps, or None if the file does not read."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return [int(f[f"ensemble_{k}"].attrs["iteration"]) for k in range(N_ENSEMBLES)]
    except (OSError, KeyError):
        return None


class _Fit:
    """A ``bayesbrdf fit`` process; its stderr lines are collected as they come."""

    def __init__(self, backend: Path, *extra, env=None) -> None:
        self.proc = subprocess.Popen(
            [
                BAYESBRDF,
                *FIT,
                "--backend",
                str(backend),
                "--out",
                str(backend.with_suffix(".nc")),
                *extra,
            ],  # fmt: skip
            env=env or _env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for raw in self.proc.stderr:
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def steps(self) -> list[int]:
        """The check points it reported (``sampling: step N of M``)."""
        return [int(m.group(1)) for ln in self.lines if (m := _STEP.search(ln))]

    def wait_for(self, predicate, timeout: float = 300) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            if predicate():
                return True
            time.sleep(0.01)
        return bool(predicate())

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.finish()

    def finish(self, timeout: float = 600) -> int:
        code = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=30)
        self.proc.stderr.close()
        return code

    @property
    def stderr(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, np.ndarray]:
    """The uninterrupted run's chains."""
    path = tmp_path_factory.mktemp("reference") / "chains.h5"
    fit = _Fit(path)
    assert fit.finish() == 0, fit.stderr
    chains = _chains(path)
    assert chains["chain_0"].shape[0] == 80  # --quick does not converge in 80 steps
    chains["path"] = path
    return chains


def _resume_to_the_end(path: Path, reference: dict, kills: list) -> None:
    """Resume once more: continued in place from what the file holds, never from 0."""
    stored = _iterations(path)
    inode = path.stat().st_ino
    fit = _Fit(path, "--resume")
    code = fit.finish()
    if stored is None:  # the kill left the file unreadable: one line, exit 2, nothing else
        _one_error_line(fit, code, path)
        pytest.skip(f"the kill left {path.name} unreadable, refused in one line: {fit.lines[-1]}")
    assert code == 0, fit.stderr
    assert path.stat().st_ino == inode  # the same file, continued, not replaced
    steps = fit.steps()
    assert steps and min(steps) > min(stored), (stored, steps, fit.stderr)
    assert _iterations(path) == [80] * N_ENSEMBLES
    got = _chains(path)
    for key, want in reference.items():
        if key == "path":
            continue
        np.testing.assert_array_equal(got[key], want, err_msg=f"{key}; steps at the kills {kills}")


@pytest.mark.slow
def test_killed_between_flushes_resumes_to_the_same_draws(reference, tmp_path):
    path = tmp_path / "chains.h5"
    rng = random.Random(20261217)
    kills = []
    fit = _Fit(path)
    for round_ in range(3):
        # once it has reported a check point (a chunk is in the file), kill at a random moment
        assert fit.wait_for(lambda f=fit: bool(f.steps())), fit.stderr
        time.sleep(rng.uniform(0.0, 0.5))
        fit.kill()
        kills.append(_iterations(path))
        assert kills[-1] is not None and min(kills[-1]) < 80, kills
        if round_ > 0:  # the resumed run got further than the one before
            assert min(kills[-1]) > min(kills[-2]), kills
        if round_ < 2:
            fit = _Fit(path, "--resume")
    _resume_to_the_end(path, reference, kills)


@pytest.mark.slow
@pytest.mark.parametrize("nth", [5, 6], ids=["in-ensemble-0-flush", "in-ensemble-1-flush"])
def test_killed_inside_a_flush_resumes_or_refuses_in_one_line(reference, tmp_path, nth):
    # iteration is set twice when the groups are made (0), then once per ensemble and flush:
    # the 5th set is inside ensemble 0's second flush, the 6th inside ensemble 1's.
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(HOOK)
    marker = tmp_path / "in-flush"
    pythonpath = os.pathsep.join(p for p in (str(hook), os.environ.get("PYTHONPATH")) if p)
    env = _env(PYTHONPATH=pythonpath, BB_TEST_FLUSH_MARKER=str(marker), BB_TEST_FLUSH_NTH=str(nth))
    path = tmp_path / "chains.h5"
    fit = _Fit(path, env=env)
    assert fit.wait_for(marker.exists), fit.stderr
    fit.kill()
    _resume_to_the_end(path, reference, [_iterations(path)])


def _refused_in_one_line(path: Path) -> str:
    before = path.read_bytes()
    fit = _Fit(path, "--resume")
    code = fit.finish()
    _one_error_line(fit, code, path)
    assert path.read_bytes() == before  # not replaced by new chains
    assert not path.with_suffix(".nc").exists()
    return fit.lines[-1]


def _one_error_line(fit: _Fit, code: int, path: Path) -> None:
    """Exit 2 and one error line naming the file, after the loading stage, before any MAP or
    sampling."""
    lines = fit.stderr.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("bayesbrdf: error:")]
    assert code == 2 and errors == lines[-1:], fit.stderr
    assert errors[0].startswith("bayesbrdf: error: cannot resume from") and str(path) in errors[0]
    assert not any(word in ln for ln in lines for word in ("MAP", "sampling")), fit.stderr


def test_a_backend_that_is_not_hdf5_is_refused_in_one_line(tmp_path):
    path = tmp_path / "chains.h5"
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # an HDF5 signature, then nothing
    assert "not a readable HDF5 file" in _refused_in_one_line(path)


@pytest.mark.slow
@pytest.mark.parametrize("keep", [0.5, 0.95])
def test_a_truncated_backend_is_refused_in_one_line(reference, tmp_path, keep):
    data = reference["path"].read_bytes()
    path = tmp_path / "chains.h5"
    path.write_bytes(data[: int(keep * len(data))])
    _refused_in_one_line(path)
