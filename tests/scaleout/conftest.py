"""A real Dask cluster (distributed.LocalCluster, 2 worker processes on 127.0.0.1) for the scale-out tests."""

from __future__ import annotations

import pytest

pytest.importorskip("distributed")

#: chunks of at least this many frames in the tests (200 in production, where a chunk's start - opening the
#: file, seeking, the run-in, an empty Jacobian cache - should cost little against its length): the
#: recordings stay short, and what is tested (the serial run's results at every cut) does not depend on it
TEST_CHUNK_FRAMES = 60


@pytest.fixture(autouse=True)
def short_chunks(monkeypatch):
    from optivib.scaleout import _chunks

    monkeypatch.setattr(_chunks, "MIN_CHUNK_FRAMES", TEST_CHUNK_FRAMES)


@pytest.fixture(scope="session")
def client():
    from optivib.scaleout import open_cluster

    with open_cluster(workers=2) as c:
        yield c
