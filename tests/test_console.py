"""The ``jaxlight`` command as a process (``jaxlight.cli.main()``, which ends with ``os._exit``): its
exit status, its output through a pipe, and the exit handlers, with the interpreter's slow teardown
skipped."""

import subprocess
import sys

from jaxlight import __version__


def _run(*args, code=None):
    argv = [sys.executable, "-c", code] if code else [sys.executable, "-m", "jaxlight.cli", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=300)


def test_version_and_a_usage_error_through_pipes(tmp_path):
    p = _run("--version")
    assert (p.returncode, p.stdout.strip()) == (0, f"jaxlight {__version__}")
    p = _run("render", str(tmp_path / "missing.json"), "-o", str(tmp_path / "a.png"))
    assert p.returncode == 2
    assert p.stderr.strip().startswith("jaxlight: error: ") and "missing.json" in p.stderr
    assert not (tmp_path / "a.png").exists()


def test_exit_handlers_run_and_buffered_output_is_flushed(tmp_path):
    mark = tmp_path / "ran"
    code = (f"import atexit, sys; atexit.register(lambda: open({str(mark)!r}, 'w').write('yes')); "
            "print('before', end=''); sys.argv = ['jaxlight', 'cache', 'info', '--cache-dir', "
            f"{str(tmp_path / 'c')!r}]; from jaxlight.cli import main; main(); print('not reached')")
    p = _run(code=code)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("before") and "jaxlight cache:" in p.stdout and "empty (no folder yet)" in p.stdout
    assert "not reached" not in p.stdout
    assert mark.read_text() == "yes"
