"""``optivib batch``: a campaign of recordings, its summary table, failures kept apart, reruns that skip
what is complete (also after a kill), and the same rows on a LocalCluster."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from optivib import OptivibError
from optivib.cli.main import main
from optivib.scaleout import SUMMARY_COLUMNS, read_manifest, run_batch
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video

FPS = 50.0
N = 180
F_HZ = {"a": 4.1, "b": 6.3, "c": 3.2, "d": 5.5}


def _write(path: Path, f_hz: float, seed: int) -> None:
    sc = Scene((120, 140), (CheckerboardTarget((70.4, 60.3), square_px=14.0,
                                               trajectory=sinusoid((0.0, 1.5), (f_hz, f_hz))),),
               n_frames=N, fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=seed)
    write_video(sc, path, codec="ffv1", pix_fmt="gray")


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    for i, (name, f) in enumerate(F_HZ.items()):
        _write(d / f"{name}.mkv", f, seed=i)
    (d / "broken.mkv").write_bytes(b"not a video at all")
    (d / "m.yaml").write_text(
        "defaults:\n"
        "  track: {target: {board: 3x3}, scale: {mm_per_px: 0.5}}\n"
        "  spectrum: {peaks: 2}\n"
        "recordings:\n"
        "  - glob: '[ab].mkv'\n"
        "  - video: c.mkv\n"
        "    name: third\n"
        "    track: {input: {stop: 150}}\n"
        "  - video: broken.mkv\n"
        "  - video: d.mkv\n")
    return d


def _rows(path):
    with open(path, newline="") as f:
        return {r["recording"]: r for r in csv.DictReader(f)}


def test_a_campaign_gives_one_folder_per_recording_and_a_summary(campaign, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    code = main(["-q", "batch", str(campaign / "m.yaml"), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 4 and "1 of 5 recordings failed" in err  # the broken file; the others went on
    rows = _rows(out / "summary.csv")
    assert list(rows) == ["a", "b", "third", "broken", "d"]
    for name, f_hz in (("a", 4.1), ("b", 6.3), ("third", 3.2), ("d", 5.5)):
        r = rows[name]
        assert r["status"] == "ok" and r["error"] == ""
        assert {"points.csv", "targets.csv", "run.json", "batch.json"} <= {p.name for p in (out / name).iterdir()}
        n = 150 if name == "third" else N
        assert int(r["frames"]) == n and float(r["valid_fraction"]) == 1.0
        # a pure tone: the interpolated peak lies well within a tenth of a bin (fs / n) of it
        assert abs(float(r["peak1_hz"]) - f_hz) < 0.1 * FPS / n
        # RMS of a 1.5 px = 0.75 mm sinusoid: amplitude / sqrt(2), within the record's partial periods
        assert float(r["rms_dy_mm"]) == pytest.approx(0.75 / np.sqrt(2), rel=0.05)
        assert float(r["rms_dx_px"]) < 0.01
    assert rows["broken"]["status"] == "failed" and "not a readable video" in rows["broken"]["error"]
    import pyarrow.parquet as pq

    table = pq.read_table(out / "summary.parquet").to_pydict()
    assert tuple(table) == SUMMARY_COLUMNS and table["recording"] == list(rows)
    assert table["peak1_hz"][0] == pytest.approx(float(rows["a"]["peak1_hz"]), rel=1e-9)

    # a rerun redoes only what is not complete: the failed recording; and it reads no complete recording's
    # bytes again, their files' names, sizes and times being those batch.json recorded (the broken file
    # left no folder, so no record)
    import optivib.scaleout._batch as batch_module

    before = {n: (out / n / "points.csv").stat().st_mtime_ns for n in ("a", "b", "third", "d")}
    recs = read_manifest(campaign / "m.yaml")
    hashed = []
    with monkeypatch.context() as m:
        m.setattr(batch_module, "input_sha256", lambda source, real=batch_module.input_sha256:
                  hashed.append(Path(source).name) or real(source))
        res = run_batch(recs, out)
    assert hashed == ["broken.mkv"]
    assert (res.n_done, res.n_skipped, res.n_failed) == (1, 4, 1)
    assert before == {n: (out / n / "points.csv").stat().st_mtime_ns for n in before}
    assert _rows(out / "summary.csv") == rows | {"broken": _rows(out / "summary.csv")["broken"]}
    # a file touched but unchanged is hashed again, found the same, and not redone
    st = os.stat(rows["a"]["input"])
    os.utime(rows["a"]["input"], ns=(st.st_atime_ns, st.st_mtime_ns + 10 ** 9))
    res = run_batch(recs, out)
    assert (res.n_done, res.n_skipped) == (1, 4) and res.rows[0]["status"] == "ok"

    # changed settings make a recording incomplete again
    changed = [r if r.name != "a" else type(r)(r.name, r.source, r.config.updated({"input": {"stop": 120}}), r.spectrum)
               for r in recs]
    res = run_batch(changed, out)
    assert res.n_done == 2 and res.rows[0]["frames"] == 120


def test_a_killed_batch_is_finished_by_running_it_again(campaign, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "optivib.cli.main", "-qq", "batch", str(campaign / "m.yaml"), "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t_end = time.monotonic() + 120
        while not (out / "b" / "batch.json").exists() and time.monotonic() < t_end and proc.poll() is None:
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)  # during the third recording (or later)
    finally:
        proc.wait(30)
    done_before = {n: json.loads((out / n / "batch.json").read_text())["status"]
                   for n in ("a", "b", "third", "broken", "d") if (out / n / "batch.json").exists()}
    assert {"a", "b"} <= set(done_before)
    mtimes = {n: (out / n / "points.csv").stat().st_mtime_ns for n in done_before if done_before[n] == "ok"}
    # the summary never claims more than is done, and lags batch.json by at most the recording whose
    # row was being published when the kill came (batch.json is written first: the rerun reuses it)
    summary = _rows(out / "summary.csv")
    claimed = {n for n, r in summary.items() if r["status"] != "pending"}
    assert claimed <= set(done_before) and len(set(done_before) - claimed) <= 1
    assert all(summary[n]["status"] == done_before[n] for n in claimed)
    res = run_batch(read_manifest(campaign / "m.yaml"), out)
    assert res.n_skipped == len(mtimes)  # nothing redone ...
    assert mtimes == {n: (out / n / "points.csv").stat().st_mtime_ns for n in mtimes}
    rows = _rows(out / "summary.csv")  # ... and nothing lost
    assert [r["status"] for r in rows.values()] == ["ok", "ok", "ok", "failed", "ok"]


def test_the_cluster_gives_the_serial_rows(client, campaign, tmp_path):
    recs = [r for r in read_manifest(campaign / "m.yaml") if r.name in ("a", "broken")]
    serial = run_batch(recs, tmp_path / "serial")
    par = run_batch(recs, tmp_path / "par", cluster=client)
    drop = {"elapsed_s"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in serial.rows] == \
        [{k: v for k, v in r.items() if k not in drop} for r in par.rows]
    assert (tmp_path / "serial" / "a" / "targets.csv").read_bytes() == (tmp_path / "par" / "a" / "targets.csv").read_bytes()
    # fewer recordings than workers: the recording is split across the cluster, with the same numbers
    one = run_batch(recs[:1], tmp_path / "one", cluster=client)
    assert {k: v for k, v in one.rows[0].items() if k not in drop} == \
        {k: v for k, v in serial.rows[0].items() if k not in drop}
    assert json.loads((tmp_path / "one" / "a" / "run.json").read_text())["parallel"]["mode"] == "chunks"
    assert (tmp_path / "one" / "a" / "targets.csv").read_bytes() == (tmp_path / "serial" / "a" / "targets.csv").read_bytes()


def test_manifest_problems_are_all_reported_before_anything_starts(campaign, tmp_path, capsys):
    m = tmp_path / "bad.yaml"
    m.write_text(f"defaults: {{track: {{target: {{board: 3x3}}}}}}\n"
                 f"recordings:\n"
                 f"  - video: {campaign / 'a.mkv'}\n    trak: {{}}\n"
                 f"  - video: {campaign / 'missing.mkv'}\n"
                 f"  - glob: '{campaign}/*.avi'\n"
                 f"  - video: {campaign / 'b.mkv'}\n    track: {{target: {{bord: 3x3}}}}\n"
                 f"  - video: {campaign / 'c.mkv'}\n    spectrum: {{fmax: 3}}\n")
    out = tmp_path / "out"
    code = main(["batch", str(m), "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1
    for what in ("unknown key 'trak'", "missing.mkv: no such file", "matches no file", "bord",
                 "unknown spectrum option 'fmax'"):
        assert what in err, what
    assert not out.exists()


@pytest.mark.parametrize("text, message", [
    ("[", "not valid YAML"),
    ("recordings: []\n", "expected a list of recordings"),
    ("{recordings: [{video: a.mkv}], extra: 1}\n", "unknown key 'extra'"),
    ("- video: a.mkv\n  glob: '*.mkv'\n", "exactly one of video: and glob:"),
    ("{defaults: {track: {target: {board: 3x3}}}, recordings: [{video: a.mkv}, {video: a.mkv}]}\n",
     "two recordings named 'a'"),
])
def test_manifest_errors(campaign, tmp_path, text, message):
    m = campaign / f"case{abs(hash(text)) % 10**6}.yaml"
    m.write_text(text)
    with pytest.raises(OptivibError, match=message):
        read_manifest(m)
