"""``optivib track --workers/--scheduler`` from the command line."""

from __future__ import annotations

import numpy as np

from optivib.cli.main import main
from optivib.scaleout import _cluster
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_npy


def test_track_on_a_scheduler_prints_its_dashboard_and_writes_the_serial_files(client, tmp_path, capsys):
    """``--scheduler``: the session's LocalCluster (``--workers N`` starts one the same way, open_cluster)."""
    sc = Scene((120, 140), (CheckerboardTarget((70.4, 60.3), square_px=14.0,
                                               trajectory=sinusoid((2.3, 1.5), (4.1, 2.7))),),
               n_frames=160, fps_hz=50.0, noise_sigma=2.0, blur_sigma_px=0.8, seed=3)
    stack = write_npy(sc, tmp_path / "clip.npy")
    args = ["track", str(stack), "--board", "3x3", "--fps", "50"]
    assert main([*args, "-o", str(tmp_path / "serial")]) == 0
    capsys.readouterr()
    assert main([*args, "--scheduler", client.scheduler.address, "-o", str(tmp_path / "par")]) == 0
    out, err = capsys.readouterr()
    assert "Dask dashboard: http://127.0.0.1:" in err
    assert "tracked in 2 chunks on 2 workers" in out  # (160 - 30) frames: two chunks of 60 or more (conftest)
    for f in ("points.csv", "targets.csv"):
        assert (tmp_path / "serial" / f).read_bytes() == (tmp_path / "par" / f).read_bytes()


def test_workers_starts_a_local_cluster_on_127_0_0_1(capsys):
    from optivib.scaleout import open_cluster

    links = []
    with open_cluster(workers=1, on_dashboard=links.append) as c:
        assert c.scheduler.address.startswith("tcp://127.0.0.1:") and len(c.nthreads()) == 1
        assert all(a.startswith("tcp://127.0.0.1:") for a in c.nthreads())
    assert links and links[0].startswith("http://127.0.0.1:")


def test_an_unreachable_scheduler_is_one_line_and_nothing_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_cluster, "CONNECT_TIMEOUT_S", 1.0)
    stack = tmp_path / "clip.npy"
    np.save(stack, np.zeros((3, 40, 40), np.uint8))
    out = tmp_path / "out"
    code = main(["track", str(stack), "--board", "3x3", "--scheduler", "tcp://127.0.0.1:9", "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1
    assert "--scheduler tcp://127.0.0.1:9: no Dask scheduler answered within 1 s" in err
    assert not out.exists()


def test_workers_and_scheduler_together_is_an_error(tmp_path, capsys):
    code = main(["track", "x.npy", "--board", "3x3", "--workers", "2", "--scheduler", "tcp://127.0.0.1:9",
                 "-o", str(tmp_path / "o")])
    assert code == 1 and "give one of them, not both" in capsys.readouterr().err
