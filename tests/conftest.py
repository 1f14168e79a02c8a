"""Suite-wide test settings.

Hypothesis runs derandomized (its examples are derived from each test, the same
on every run and machine), so CI is reproducible, like the suite's other seeded
randomness.  To explore new examples locally:
``HYPOTHESIS_PROFILE=explore python -m pytest tests/test_inverse_properties.py``.
"""

import os

from hypothesis import settings

settings.register_profile("cpe", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", derandomize=False, deadline=None, print_blob=True, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "cpe"))

# Test artefacts (the live view's screenshots): a test adds its files with
# ``request.config.stash[ARTEFACTS].append(path)``; the summary names them so the
# CI log says where they are.
import pytest  # noqa: E402

ARTEFACTS = pytest.StashKey[list]()


def pytest_configure(config):
    config.stash[ARTEFACTS] = []


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    paths = config.stash.get(ARTEFACTS, [])
    if paths:
        terminalreporter.section("test artefacts")
        for p in paths:
            terminalreporter.write_line(str(p))
