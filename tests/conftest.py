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
