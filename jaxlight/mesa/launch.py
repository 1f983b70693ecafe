"""How the Mesa oracles run their GL side: one child process per call.

All GL work happens in a fresh Python process, so that ``PYOPENGL_PLATFORM=osmesa`` and the
GL library never enter the calling process (a test run, a benchmark, a notebook). The plans
go in and the results come out through files in a temporary folder.

The child loads this folder as a package of its own, under a private name, and runs
:func:`.child.main`: so it imports NumPy and PyOpenGL only, neither jaxlight nor JAX, and it
runs exactly the files the caller imported (whichever copy of jaxlight that is).

Drivers: ``"llvmpipe"`` (default) or ``"softpipe"`` (``GALLIUM_DRIVER=softpipe`` and
``DRAW_USE_LLVM=0``, because softpipe with LLVM draw crashes in feedback mode). Unless the
environment says otherwise the child runs llvmpipe with ``LP_NUM_THREADS=1`` (the output is
bitwise the same for any thread count).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

__all__ = ["DRIVERS", "ORACLE_THREADS", "check_driver", "child_env", "run_child"]

DRIVERS = ("llvmpipe", "softpipe")
ORACLE_THREADS = object()  # keep the oracles' LP_NUM_THREADS (1 unless the environment sets it)
_MAX_THREADS = 1024
_PACKAGE = Path(__file__).resolve().parent
# argv: this package's __init__.py, its folder, then the child's own arguments
_BOOT = """\
import importlib.util, sys
spec = importlib.util.spec_from_file_location("_jaxlight_mesa", sys.argv[1], submodule_search_locations=[sys.argv[2]])
package = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = package
spec.loader.exec_module(package)
from _jaxlight_mesa.child import main
sys.exit(main(sys.argv[3:]))
"""


def check_driver(driver: str) -> str:
    if driver not in DRIVERS:
        raise ValueError(f"driver: {driver!r} is not one of {DRIVERS}")
    return driver


def child_env(driver: str, threads: Any = ORACLE_THREADS) -> dict[str, str]:
    """The child's environment: the caller's, with the GL platform, the Gallium driver and
    llvmpipe's thread count (``threads``: ORACLE_THREADS, None for llvmpipe's default of one
    rasterizer thread per core, or an int)."""
    check_driver(driver)
    env = dict(os.environ)
    env["PYOPENGL_PLATFORM"] = "osmesa"
    env["GALLIUM_DRIVER"] = driver
    if driver == "softpipe":
        env["DRAW_USE_LLVM"] = "0"
    else:
        env.pop("DRAW_USE_LLVM", None)
    if threads is ORACLE_THREADS:
        env.setdefault("LP_NUM_THREADS", "1")
    elif threads is None:
        env.pop("LP_NUM_THREADS", None)
    else:
        if isinstance(threads, bool) or not isinstance(threads, int) or not 0 <= threads <= _MAX_THREADS:
            raise ValueError(f"threads: expected None or an integer in [0, {_MAX_THREADS}], got {threads!r}")
        env["LP_NUM_THREADS"] = str(threads)
    return env


def run_child(kind: str, args: list[str], driver: str, timeout: float,
              threads: Any = ORACLE_THREADS) -> subprocess.CompletedProcess:
    """Run the ``kind`` child (``"vertex"``, ``"image"`` or ``"glsl"``) with ``args``."""
    # -P: the child does not search the current folder for modules
    cmd = [sys.executable, "-P", "-c", _BOOT, str(_PACKAGE / "__init__.py"), str(_PACKAGE), kind, *args]
    return subprocess.run(cmd, env=child_env(driver, threads), capture_output=True, text=True, timeout=timeout)
