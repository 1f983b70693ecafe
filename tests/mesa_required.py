"""The Mesa tests' gate: skip a test with the reason when Mesa cannot run the oracle it
needs here, but fail it under ``CI=true`` (the project rule: with CI=true the Mesa tests
must run, never skip). The reason comes from :func:`jaxlight.mesa.unavailable_reason`."""

from __future__ import annotations

import os

import pytest

from jaxlight import mesa


def _ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1")


def require_mesa(driver: str = "llvmpipe") -> None:
    """Mesa's vertex oracle (an OSMesa context with ``driver``) must be usable."""
    reason = mesa.unavailable_reason(driver)
    if reason is None:
        return
    if _ci():
        pytest.fail(f"CI=true and the Mesa oracle ({driver}) is unavailable, so the Mesa tests cannot run: {reason}")
    pytest.skip(f"Mesa/OSMesa ({driver}) not available: {reason}")


def require_glsl(driver: str = "llvmpipe") -> None:
    """Mesa's GLSL oracle (the per-fragment program compiles and draws) must be usable."""
    require_mesa(driver)
    reason = mesa.unavailable_reason(driver, needs="glsl")
    if reason is None:
        return
    if _ci():
        pytest.fail(f"CI=true and the Mesa GLSL oracle is unavailable: {reason}")
    pytest.skip(f"Mesa GLSL oracle not available: {reason}")
