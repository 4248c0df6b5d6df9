"""A real Dask cluster (distributed.LocalCluster, 2 worker processes on 127.0.0.1) for the scale-out tests."""

from __future__ import annotations

import pytest

pytest.importorskip("distributed")


@pytest.fixture(scope="session")
def client():
    from optivib.scaleout import open_cluster

    with open_cluster(workers=2) as c:
        yield c
