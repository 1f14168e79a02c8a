"""Where the reference vectors are.

Order: ``$CPE_VECTORS``; ``../shared/vectors`` beside the repository (how CI and
the developers' machines lay it out); ``/work/shared/vectors``; the copy in
``tests/vectors``.  The first that exists wins.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COPY = REPO / "tests" / "vectors"


def _find() -> Path:
    candidates = [os.environ.get("CPE_VECTORS"), REPO.parent / "shared" / "vectors", "/work/shared/vectors", COPY]
    for c in candidates:
        if c and (Path(c) / "forward_model.jsonl").is_file():
            return Path(c)
    raise FileNotFoundError("reference vectors not found; set CPE_VECTORS or keep tests/vectors")


VECTORS = _find()
SAMPLE = VECTORS / "sample_capture"
