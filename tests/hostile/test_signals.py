"""Signals and exit statuses in real processes (``python -m jaxlight.cli``): Ctrl-C while JAX
loads or XLA compiles is one line and status 130 with nothing written, SIGTERM is 143 with
nothing written, Ctrl-C while a fit iterates stops it within a couple of seconds with the
best fit so far written completely and marked interrupted."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from jaxlight.cli.signals import GRACE
from jaxlight.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]
# enough work that compiling takes seconds: 32 spot lights with attenuation on a sphere
HEAVY = {"lighting": True, "max_lights": 32, "mesh": {"primitive": {"type": "sphere", "segments": 24, "rings": 12}},
         "camera": {"eye": [0, 0, 4], "center": [0, 0, 0]}, "viewport": [96, 96],
         "lights": [{"enabled": True, "position": [np.cos(i), np.sin(i), 3, 1], "spot_cutoff": 20 + i,
                     "spot_exponent": i % 7, "linear_attenuation": 0.1 * i, "specular": [0.5, 0.5, 0.5, 1]}
                    for i in range(32)],
         "material": {"specular": [1, 1, 1, 1], "shininess": 30}}


def _interactive_signals():
    """In the child before it starts: SIGINT and SIGTERM as a shell's foreground job has them.
    A suite started in the background (``cmd &`` without job control) inherits Ctrl-C
    ignored, and jaxlight keeps an ignored Ctrl-C ignored (as under nohup)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Child:
    """``python -m jaxlight.cli ARGS`` in ``cwd``, its stderr collected as it comes."""

    def __init__(self, args, cwd):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
        env.pop("JAXLIGHT_TRACEBACK", None)
        self.p = subprocess.Popen([sys.executable, "-m", "jaxlight.cli", *args], cwd=cwd, env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  preexec_fn=_interactive_signals)
        self.err = b""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for chunk in iter(lambda: self.p.stderr.read1(4096), b""):
            self.err += chunk

    def wait_for_main(self, timeout=60.0):
        """Until the dispatcher runs (its signal watchdog is the process's second thread)."""
        tasks = Path(f"/proc/{self.p.pid}/task")
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.p.poll() is None:
            if len(os.listdir(tasks)) >= 2:
                return
            time.sleep(0.01)
        raise AssertionError(f"jaxlight did not start: {self.err!r}")

    def signal_and_wait(self, signum, timeout):
        """Send ``signum``; (exit status, seconds until it exited, stderr)."""
        assert self.p.poll() is None, f"finished before the signal: {self.err!r}"
        t0 = time.monotonic()
        self.p.send_signal(signum)
        try:
            code = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise AssertionError(f"still running {timeout} s after the signal: {self.err!r}") from None
        elapsed = time.monotonic() - t0
        self._reader.join(5)
        return code, elapsed, self.err.decode()


def _leftovers(d: Path, inputs):
    return sorted(p.name for p in d.iterdir() if p.name not in inputs)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc (Linux)")
@pytest.mark.parametrize("signum, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_a_signal_while_loading_or_compiling_writes_nothing(tmp_path, signum, code, word):
    (tmp_path / "scene.json").write_text(json.dumps(HEAVY))
    child = Child(["render", "scene.json", "-o", "out.exr", "--mode", "soft", "--no-cache"], tmp_path)
    child.wait_for_main()
    time.sleep(1.5)  # importing JAX, reading the scene or compiling
    status, elapsed, err = child.signal_and_wait(signum, timeout=GRACE + 20)
    assert status == code, err
    assert err.strip().splitlines() == [f"jaxlight: {word}"], err
    assert elapsed < GRACE + 5, elapsed
    assert _leftovers(tmp_path, {"scene.json"}) == []


@pytest.mark.slow  # a fit compiles before it iterates (~30 s on 2 loaded cores)
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc (Linux)")
def test_ctrl_c_while_a_fit_iterates_writes_the_best_fit_so_far(tmp_path):
    scene = {"lighting": True, "lights": [{"enabled": True, "position": [1, 1, 2, 0]}], "viewport": [24, 24],
             "camera": {"eye": [0, 0, 3], "center": [0, 0, 0]},
             "mesh": {"primitive": {"type": "sphere", "segments": 16, "rings": 8}}}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    np.save(tmp_path / "t.npy", np.full((24, 24, 4), 0.3, np.float32))
    child = Child(["fit", "scene.json", "--target", "t.npy", "--free", "front.diffuse,front.ambient", "--solver", "adam",
                   "--max-steps", "1000000", "-o", "fit.json", "--no-cache"], tmp_path)
    end = time.monotonic() + 240
    while time.monotonic() < end and child.p.poll() is None:  # until the progress bar shows some steps
        steps = [int(n) for n in re.findall(rb"(\d+)/1000000", child.err)]
        if steps and max(steps) >= 3:
            break
        time.sleep(0.05)
    status, elapsed, err = child.signal_and_wait(signal.SIGINT, timeout=30)
    assert status == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    assert elapsed < 5, elapsed  # one step, then the scene: nothing is compiled after Ctrl-C
    assert _leftovers(tmp_path, {"scene.json", "t.npy"}) == ["fit.json"]  # no side-by-side, no temporary file
    fitted = load_scene(tmp_path / "fit.json")
    assert fitted.description.startswith("jaxlight fit: INTERRUPTED")
    assert np.all(np.isfinite(np.asarray(fitted.state.front.diffuse)))


def test_exit_statuses_of_the_real_command(tmp_path):
    (tmp_path / "bad.json").write_text('{"mesh": {"primitive": {"type": "sphere", "segments": 40000, "rings": 40000}}}')
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    run = lambda *a: subprocess.run([sys.executable, "-m", "jaxlight.cli", *a], cwd=tmp_path, env=env,  # noqa: E731
                                    capture_output=True, text=True, timeout=120)
    bad = run("shade", "bad.json", "-o", "o.npy", "--no-cache")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "mesh.primitive.segments = 40000" in bad.stderr
    assert run("--version").returncode == 0
    usage = run("shade")
    assert usage.returncode == 2 and usage.stderr.startswith("jaxlight: error: ") and "Traceback" not in usage.stderr
    assert _leftovers(tmp_path, {"bad.json"}) == []


WATCHED = """
import sys, time
import numpy as np
from jaxlight.cli.signals import handled
a = np.random.default_rng(0).random(30_000_000)
with handled("jaxlight", hard_exit=True):
    print("ready", flush=True)
    np.sort(a, kind="mergesort")  # seconds in C, where Python's handlers cannot run
    print("sorted", flush=True)
"""


@pytest.mark.slow
@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_the_watchdog_ends_a_process_stuck_in_c(tmp_path, signum, code):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", WATCHED], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=_interactive_signals)
    assert p.stdout.readline() == b"ready\n"
    time.sleep(0.2)
    t0 = time.monotonic()
    p.send_signal(signum)
    status = p.wait(60)
    elapsed = time.monotonic() - t0
    out, err = p.stdout.read(), p.stderr.read().decode()
    assert status == code and out == b"", (status, out, err)  # before the sort returned
    assert err == f"jaxlight: {'interrupted' if code == 130 else 'terminated'}\n"
    assert elapsed < GRACE + 2.5, elapsed  # the handler, or the watchdog after GRACE
