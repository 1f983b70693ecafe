"""The hostile-input suite (issue 21): table-driven command-line cases (``cases_*``, run by
``test_cases.py``), signals in real subprocesses (``test_signals.py``) and the limits' units."""
