"""Pose sources fused online inside ``optivib monitor`` (the ``fusion`` section), against the offline fusion."""

from __future__ import annotations

import sqlite3
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib import OptivibError
from optivib.monitor import MonitorOptions, load_monitor_config, run_monitor
from optivib.pose import Weights, fuse, read_tum
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video

SIG = {"slam": [4e-3, 6e-3, 2e-3, 5e-3, 4e-3, 9e-3], "marker": [2e-3, 2.5e-3, 3e-3, 1.4e-2, 1e-2, 1.7e-2]}


def _lines(t, seed, valid):
    rng = np.random.default_rng(seed)
    p = np.stack([0.5 * np.sin(0.3 * t), 0.3 * np.cos(0.2 * t), 0.1 + 0.005 * t], axis=1)
    r = Rotation.from_euler("xyz", np.stack([0.2 * np.sin(0.4 * t), 0.1 + 0 * t, 3.0 + 0.4 * np.sin(t)], axis=1))
    p = p + rng.normal(0, 3e-3, p.shape)
    q = (Rotation.from_rotvec(rng.normal(0, 5e-3, (t.size, 3))) * r).as_quat()
    return [f"{a:.6f} {x:.9f} {y:.9f} {z:.9f} {b:.9f} {c:.9f} {d:.9f} {e:.9f}\n" if ok else
            f"{a:.6f} nan nan nan nan nan nan nan\n" for a, (x, y, z), (b, c, d, e), ok in zip(t, p, q, valid)]


def test_monitor_fuses_pose_sources_online_like_the_offline_fusion(tmp_path):
    sc = Scene((120, 160), (CheckerboardTarget((80.3, 60.2), square_px=12.0,
                                               trajectory=sinusoid((0.5, 0.3), (2.0, 3.1))),),
               n_frames=150, fps_hz=50.0, noise_sigma=2.0, blur_sigma_px=0.8, seed=3)
    video = write_video(sc, tmp_path / "clip.mkv", codec="ffv1", pix_fmt="gray")
    ta = np.arange(0.0, 2.5, 0.05)
    tb = np.arange(0.01, 2.5, 1 / 30)
    va = ~((ta > 0.8) & (ta < 1.2))                   # SLAM lost for 0.4 s
    vb = ~((tb > 1.5) & (tb < 1.8)) & ~((tb > 1.0) & (tb < 1.1))  # markers out twice, once inside the SLAM gap
    feeds = {"slam": (ta, _lines(ta, 1, va)), "marker": (tb, _lines(tb, 2, vb))}
    paths = {n: tmp_path / f"{n}.txt" for n in feeds}
    for p in paths.values():
        p.write_text("# t tx ty tz qx qy qz qw\n")

    def producers():  # both sources append in real time, as SLAM and a motion-capture bridge would
        t0 = time.monotonic()
        merged = sorted((t, n, line) for n, (ts, lines) in feeds.items() for t, line in zip(ts, lines))
        for t, n, line in merged:
            time.sleep(max(0.0, t - (time.monotonic() - t0)))
            with open(paths[n], "a") as f:
                f.write(line)

    doc = {"target": {"board": "3x3"},
           "fusion": {"sources": [{"name": "slam", "tum": str(paths["slam"])},
                                  {"name": "marker", "tum": str(paths["marker"])}],
                      "sigmas": SIG, "max_age_s": 0.15, "max_gap_s": 0.08}}
    mc = load_monitor_config(doc=doc)
    th = threading.Thread(target=producers, daemon=True)
    th.start()
    store = tmp_path / "p.sqlite"
    res = run_monitor(str(video), store, mc.measure, MonitorOptions(realtime=True), fusion=mc.fusion)
    th.join(10)
    assert res.status == "stopped" and not th.is_alive()
    db = sqlite3.connect(store)
    rows = db.execute("SELECT t_s, x_m, y_m, z_m, qx, qy, qz, qw, state FROM poses ORDER BY t_s").fetchall()
    alarms = db.execute("SELECT rule, state, t_s FROM alarms ORDER BY id").fetchall()
    db.close()
    # the offline fusion of the finished files, with the same settings
    srcs = [read_tum(paths["slam"], name="slam"), read_tum(paths["marker"], name="marker")]
    w = Weights.from_sigmas(["slam", "marker"], [SIG["slam"], SIG["marker"]])
    off = fuse(srcs, weights=w, max_age_s=0.15, max_gap_s=0.08)
    got = np.array([r[:8] for r in rows], float)
    np.testing.assert_array_equal(got[:, 0], off.t_s)
    assert [r[8] for r in rows] == list(off.state)
    np.testing.assert_allclose(got[:, 1:4], off.traj.position_m, atol=1e-12)
    np.testing.assert_allclose(got[:, 4:8], off.traj.quat_xyzw, atol=1e-12)
    assert {"FUSED", "SLAM_ONLY", "MARKER_ONLY", "HALT"} <= set(off.state)
    # HALT is an alarm: raised when no source is left, cleared when one returns, once per outage
    halt = [(s, t) for rule, s, t in alarms if rule == "fusion-halt"]
    entering = [t for t, p, s in off.transitions if s == "HALT"]
    assert [s for s, _ in halt] == ["raised", "cleared"] * len(entering)
    np.testing.assert_allclose([t for s, t in halt if s == "raised"], entering)


@pytest.mark.parametrize("fusion, needle", [
    ({"sources": [{"name": "a", "tum": "a.txt"}], "sigmas": {"a": [1, 1, 1, 1, 1]}, "max_age_s": 0.2},
     "fusion.sigmas.a: expected 6 positive numbers"),
    ({"sources": [{"name": "a", "file": "a.txt"}], "sigmas": {"a": [1] * 6}, "max_age_s": 0.2},
     "fusion.sources[0]"),
    ({"sources": [{"name": "a", "tum": "a.txt"}], "sigmas": {"a": [1] * 6}, "max_age_s": 0.2, "max_gap_s": 0.5},
     "fusion.max_gap_s"),
    ({"sources": [{"name": "a", "tum": "a.txt"}], "sigmas": {"a": [1] * 6}, "max_age": 0.2}, "fusion.max_age"),
])
def test_fusion_section_errors_name_the_key(fusion, needle):
    with pytest.raises(OptivibError) as e:
        load_monitor_config(doc={"fusion": fusion})
    assert needle in str(e.value)
