"""jaxlight's benchmarks, installed with the package: ``jaxlight bench`` (or ``python -m
jaxlight.bench``) runs every suite in a process of its own and writes ``report.json``,
``report.md`` and PNG plots (:mod:`.driver`, :mod:`.report`).

Suites: per-vertex lighting against vectorised NumPy (:mod:`.bench_lighting`), whole-frame
rendering against Mesa and Mitsuba 3 (:mod:`.bench_render`), error against run time
(:mod:`.bench_accuracy`), per-fragment shading against Mesa's GLSL (:mod:`.bench_per_fragment`)
and inverse rendering (:mod:`.bench_fit`). Importing this package imports nothing heavy.
"""
