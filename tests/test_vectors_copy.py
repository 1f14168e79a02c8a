"""The repository's copy of the reference vectors equals the shared folder's."""

import pytest

from .shared_vectors import COPY, VECTORS


@pytest.mark.skipif(VECTORS == COPY, reason="no shared folder beside the repository: the copy is all there is")
def test_copy_matches_the_shared_vectors():
    shared = sorted(p.relative_to(VECTORS) for p in VECTORS.rglob("*") if p.is_file())
    for rel in shared:
        assert (COPY / rel).read_bytes() == (VECTORS / rel).read_bytes(), f"tests/vectors/{rel} is stale"
