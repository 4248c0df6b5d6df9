"""Pose file formats: round trips, hand-written snippets of each format, and the error messages."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib._errors import OptivibError
from optivib.pose import (Trajectory, read_euroc, read_kitti, read_motive_csv, read_pose_csv, read_trajectory, read_tum,
                          write_kitti, write_motive_csv, write_pose_csv, write_tum)

# Writers print 9 decimals for t, positions (m) and quaternion components: the round-trip error is at most
# half a unit in the 9th decimal (5e-10) plus float noise -> atol 1e-9.  Motive positions are printed in mm
# with 6 decimals (5e-10 m) -> same tolerance.  KITTI prints matrix elements %.9e (relative 5e-10 of values
# <= 1) -> quaternions from the re-orthonormalised matrix within ~1e-9; 2e-9 leaves room.
ATOL = 1e-9


def _traj(n=20, invalid=(), seed=0):
    rng = np.random.default_rng(seed)
    t = 0.5 + np.arange(n) / 120.0
    p = rng.normal(scale=0.8, size=(n, 3))
    q = Rotation.random(n, random_state=seed).as_quat()
    v = np.ones(n, bool)
    v[list(invalid)] = False
    return Trajectory.from_arrays(t, p, q, valid=v, name="x")


def _same_rot(q1, q2, atol):
    # q and -q are the same rotation: compare the geodesic angle between them
    ang = (Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude()
    assert np.max(ang) < atol


def _assert_equal(a, b, atol=ATOL, rot_atol=2 * ATOL):
    np.testing.assert_allclose(a.t_s, b.t_s, atol=atol, rtol=0)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.position_m[a.valid], b.position_m[b.valid], atol=atol, rtol=0)
    _same_rot(a.quat_xyzw[a.valid], b.quat_xyzw[b.valid], rot_atol)
    assert np.all(np.isnan(b.position_m[~b.valid]))


# ----------------------------------------------------------------------------- round trips
def test_tum_roundtrip(tmp_path):
    tr = _traj(invalid=[3, 7])
    f = tmp_path / "a.txt"
    write_tum(f, tr)  # default: invalid samples skipped (what SLAM tools expect)
    back = read_tum(f)
    assert back.frame == "slam" and back.name == "a"
    _assert_equal(tr.select(tr.valid), back)
    # with invalid="nan" they survive as invalid samples (TUM has no reason field -> "not_finite")
    write_tum(f, tr, invalid="nan")
    back = read_tum(f)
    _assert_equal(tr, back)
    assert list(back.reason[[3, 7]]) == ["not_finite", "not_finite"]
    assert read_trajectory(f).n == tr.n  # auto-detected as TUM


def test_kitti_roundtrip(tmp_path):
    tr = _traj(invalid=[0, 5])
    f, ft = tmp_path / "00.txt", tmp_path / "times.txt"
    write_kitti(f, tr, ft, invalid="nan")
    back = read_kitti(f, ft)
    _assert_equal(tr, back)
    write_kitti(f, tr, ft)
    back = read_trajectory(f)  # auto: 12 fields -> KITTI, times.txt found next to it
    _assert_equal(tr.select(tr.valid), back)


def test_motive_roundtrip(tmp_path):
    tr = _traj(invalid=[2, 3, 4])
    f = tmp_path / "take.csv"
    for unit in ("Millimeters", "Meters"):
        write_motive_csv(f, tr, body="Tool", length_unit=unit)
        back = read_trajectory(f)  # auto: "Format Version" -> Motive
        _assert_equal(tr, back)
        assert list(back.reason[[2, 3, 4]]) == ["dropout"] * 3
        assert back.name == "Tool" and back.meta["length_unit"] == unit


@pytest.mark.parametrize("euler", [None, "xyz", "ZYX"])
def test_pose_csv_roundtrip(tmp_path, euler):
    tr = _traj(invalid=[1, 9])
    r = np.array(tr.reason, dtype=object)
    r[9] = "occluded"
    tr = Trajectory(t_s=tr.t_s, position_m=tr.position_m, quat_xyzw=tr.quat_xyzw, valid=tr.valid, reason=r)
    f = tmp_path / "p.csv"
    write_pose_csv(f, tr, euler=euler)
    back = read_trajectory(f, euler=euler)
    # Euler angles printed to 1e-9 deg (1.7e-11 rad) - well inside the tolerance, away from gimbal lock;
    # near gimbal lock (middle angle near +-90 deg) the other two are ill-conditioned, hence 1e-7 there.
    _assert_equal(tr, back, rot_atol=2 * ATOL if euler is None else 1e-7)
    assert list(back.reason) == list(tr.reason)  # reasons survive ("invalid" and "occluded")


# ----------------------------------------------------------------------------- hand-written files
MOTIVE = """\
Format Version,1.23,Take Name,Take 2024-05-02 10.11.12 AM,Take Notes,,Capture Frame Rate,100.000000,\
Export Frame Rate,100.000000,Capture Start Time,2024-05-02 10.11.12.123 AM,Capture Start Frame,0,\
Total Frames in Take,4,Total Exported Frames,4,Rotation Type,Quaternion,Length Units,Millimeters,\
Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body Marker,Rigid Body Marker,Rigid Body Marker
,Name,Wand,Wand,Wand,Wand,Wand,Wand,Wand,Wand,TCP,TCP,TCP,TCP,TCP,TCP,TCP,TCP,TCP:Marker1,TCP:Marker1,TCP:Marker1
,ID,1,1,1,1,1,1,1,1,2,2,2,2,2,2,2,2,2,2,2
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,W,X,Y,Z,,X,Y,Z
0,0.000000,0,0,0,1,1,2,3,0.0001,0.000000,0.000000,0.382683,0.923880,100.500000,-20.250000,1500.000000,0.000120,1,2,3
1,0.010000,0,0,0,1,1,2,3,0.0001,0.000000,0.000000,0.382683,0.923880,101.000000,-20.250000,1500.000000,0.000120,1,2,3
2,0.020000,0,0,0,1,1,2,3,0.0001,,,,,,,,,,,
3,0.030000,0,0,0,1,1,2,3,0.0001,0.000000,0.000000,0.000000,1.000000,102.000000,-20.000000,1499.000000,0.000120,1,2,3
"""


def test_motive_snippet_mm_with_dropout(tmp_path):
    f = tmp_path / "take.csv"
    f.write_text(MOTIVE)
    tr = read_motive_csv(f, body="TCP")
    assert tr.meta["bodies"] == ["Wand", "TCP"]
    np.testing.assert_allclose(tr.t_s, [0, 0.01, 0.02, 0.03])
    np.testing.assert_array_equal(tr.valid, [True, True, False, True])
    assert tr.reason[2] == "dropout"
    # mm -> m exactly (values written with 6 decimals in mm)
    np.testing.assert_allclose(tr.position_m[[0, 1, 3]], [[0.1005, -0.02025, 1.5], [0.101, -0.02025, 1.5],
                                                          [0.102, -0.02, 1.499]], atol=1e-12)
    # X,Y,Z,W = scalar-last: 45 deg about z (6-decimal quaternion -> ~1e-6 rad)
    np.testing.assert_allclose(Rotation.from_quat(tr.quat_xyzw[0]).as_rotvec(), [0, 0, np.pi / 4], atol=2e-6)
    # default body: the first one
    assert read_motive_csv(f).name == "Wand"
    with pytest.raises(OptivibError, match=r"take\.csv: no rigid body named 'Nope'; expected one of Wand, TCP"):
        read_motive_csv(f, body="Nope")


def test_motive_bad_cell_and_units(tmp_path):
    f = tmp_path / "take.csv"
    f.write_text(MOTIVE.replace("101.000000", "1o1.0"))
    with pytest.raises(OptivibError, match=r"take\.csv: line 9, column 15 \(TCP Position X\): expected a number"):
        read_motive_csv(f, body="TCP")
    f.write_text(MOTIVE.replace("Millimeters", "Inches"))
    with pytest.raises(OptivibError, match=r"take\.csv: line 1: Length Units 'Inches'"):
        read_motive_csv(f)


def test_kitti_with_times(tmp_path):
    f, ft = tmp_path / "poses.txt", tmp_path / "t.txt"
    # identity at 0, 90 deg about z at t=0.1 with translation; KITTI's %e style, 6 digits
    f.write_text("1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 "
                 "0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
                 "0 -1 0 1.5 1 0 0 -2.0 0 0 1 0.25\n")
    ft.write_text("0.000000e+00\n1.000000e-01\n")
    tr = read_kitti(f, ft)
    np.testing.assert_allclose(tr.t_s, [0, 0.1])
    np.testing.assert_allclose(tr.position_m[1], [1.5, -2.0, 0.25])
    np.testing.assert_allclose(tr.quat_xyzw[1], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    # not a rotation (scaled by 1.01) -> error naming the line
    f.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1.01 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(OptivibError, match=r"poses\.txt: line 2: expected an orthonormal rotation matrix"):
        read_kitti(f, ft)
    # count mismatch
    f.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(OptivibError, match=r"t\.txt: expected 1 times \(one per pose in .*poses\.txt\), got 2"):
        read_kitti(f, ft)
    f.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(OptivibError, match=r"poses\.txt: line 1: expected 12 fields .*got 11"):
        read_kitti(f, ft)
    f.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n")
    ft.write_text("0.1\n0.1\n")
    with pytest.raises(OptivibError, match=r"t\.txt: line 2: time 0\.1 s duplicated"):
        read_kitti(f, ft)


TUM = """\
# ground truth trajectory
# timestamp tx ty tz qx qy qz qw
1305031102.175304 1.3405 0.6266 1.6575 0.6574 0.6126 -0.2949 -0.3248

1305031102.211214 1.3303 0.6256 1.6464 0.6579 0.6161 -0.2932 -0.3189
  # indented comment
1305031102.275326\t1.3160 0.6254 1.6302 0.6609 0.6199 -0.2893 -0.3086
1305031102.311267 1.3160 0.6254 1.6302 0.6609 0.6199 -0.2893 0.0
"""


def test_tum_with_comments(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text(TUM)
    tr = read_tum(f, name="gt")
    assert tr.n == 4 and tr.name == "gt"
    np.testing.assert_array_equal(tr.meta["line"], [3, 5, 7, 8])
    np.testing.assert_allclose(tr.t_s[0], 1305031102.175304, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tr.position_m[2], [1.3160, 0.6254, 1.6302])
    # the TUM quaternions (4 decimals) have norms within 1e-3 of 1 and are normalised; the last one has
    # norm 0.95 -> flagged, not an error
    assert list(tr.valid) == [True, True, True, False]
    assert tr.reason[3] == "non_unit_quaternion"
    np.testing.assert_allclose(np.linalg.norm(tr.quat_xyzw[:3], axis=1), 1.0, atol=1e-12)


def test_tum_errors(tmp_path):
    f = tmp_path / "s.txt"
    f.write_text("# c\n0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n")
    with pytest.raises(OptivibError, match=r"s\.txt: line 3: expected 8 fields \(t tx ty tz qx qy qz qw\), got 7"):
        read_tum(f)
    f.write_text("0 0 0 0 0 0 0 1\n0.1 0 zero 0 0 0 0 1\n")
    with pytest.raises(OptivibError, match=r"s\.txt: line 2, column 3 \(ty\): expected a number, got 'zero'"):
        read_tum(f)
    f.write_text("0 0 0 0 0 0 0 1\n0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n")
    with pytest.raises(OptivibError, match=r"s\.txt: line 3: time 0\.1 s out of order \(previous sample, line 2"):
        read_tum(f)
    # a repeated time with another pose: an error naming both lines
    f.write_text("0 0 0 0 0 0 0 1\n0 0.5 0 0 0 0 0 1\n")
    with pytest.raises(OptivibError, match=r"s\.txt: line 2: time 0 s repeated with another pose \(previous "
                                           r"sample, line 1"):
        read_tum(f)
    f.write_text("# only a comment\n\n")
    with pytest.raises(OptivibError, match=r"s\.txt: no poses found \(empty file\?\)"):
        read_tum(f)
    with pytest.raises(OptivibError, match=r"nothere\.txt: cannot read"):
        read_tum(tmp_path / "nothere.txt")
    f.write_text("")
    with pytest.raises(OptivibError, match=r"s\.txt: empty file"):
        read_trajectory(f)


def test_error_messages_are_one_line(tmp_path):
    f = tmp_path / "s.csv"
    f.write_text("t_s,x_m,y_m,z_m,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n0.1,0,0,0,0,0,1\n")
    with pytest.raises(OptivibError) as e:
        read_pose_csv(f)
    assert "\n" not in str(e.value)
    assert str(e.value).endswith("s.csv: line 3: expected 8 fields (as the header), got 7")


def test_pose_csv_euler_equals_quaternion(tmp_path):
    rng = np.random.default_rng(3)
    n = 30
    t = np.arange(n) * 0.01
    p = rng.normal(size=(n, 3))
    ang = np.column_stack([rng.uniform(-170, 170, n), rng.uniform(-80, 80, n), rng.uniform(-170, 170, n)])
    fq = tmp_path / "q.csv"
    for seq in ("xyz", "ZYX"):
        R = Rotation.from_euler(seq, ang, degrees=True)
        # columns are named by axis: rx about x, ry about y, rz about z (sequence "ZYX": z first)
        by_axis = np.empty_like(ang)
        by_axis[:, ["xyz".index(a) for a in seq.lower()]] = ang
        fe = tmp_path / f"e_{seq}.csv"
        rows = ["t_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"]
        rows += [f"{t[k]:.6f},{p[k, 0] * 1e3:.9f},{p[k, 1] * 1e3:.9f},{p[k, 2] * 1e3:.9f},"
                 + ",".join(f"{v:.12f}" for v in by_axis[k]) for k in range(n)]
        fe.write_text("\n".join(rows) + "\n")
        rows = ["t_s,x_m,y_m,z_m,qx,qy,qz,qw"]
        rows += [f"{t[k]:.6f}," + ",".join(f"{v:.12f}" for v in (*p[k], *R.as_quat()[k])) for k in range(n)]
        fq.write_text("\n".join(rows) + "\n")
        te, tq = read_pose_csv(fe, euler=seq), read_pose_csv(fq)
        # both printed with 12 decimals (1e-12 m after mm->m: 1e-12 mm): equal to ~1e-11
        np.testing.assert_allclose(te.position_m, tq.position_m, atol=1e-11)
        _same_rot(te.quat_xyzw, tq.quat_xyzw, 1e-10)
    with pytest.raises(OptivibError, match=r"e_ZYX\.csv: line 1: Euler-angle columns r\*_deg need the convention"):
        read_pose_csv(tmp_path / "e_ZYX.csv")
    with pytest.raises(OptivibError, match=r"euler='xzz': expected a SciPy Euler sequence"):
        read_pose_csv(tmp_path / "e_ZYX.csv", euler="xzz")


def test_pose_csv_reads_kinematics_output(tmp_path):
    # what `optivib kinematics` writes (mm, scalar-last quaternions, within_limits, violated)
    f = tmp_path / "tcp.csv"
    f.write_text("t_s,X_mm,Y_mm,Z_mm,qx,qy,qz,qw,within_limits,violated\n"
                 "0,1000.000000,0.000000,500.000000,0.000000000,0.000000000,0.000000000,1.000000000,1,\n"
                 "0.004,1000.500000,0.000000,500.000000,0.000000000,0.000000000,0.000000000,1.000000000,0,A3\n")
    tr = read_trajectory(f)
    np.testing.assert_allclose(tr.position_m, [[1.0, 0, 0.5], [1.0005, 0, 0.5]], atol=1e-12)
    assert tr.valid.all()
    np.testing.assert_array_equal(tr.meta["within_limits"], [True, False])


def test_pose_csv_errors_and_flags(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("t_s,x_m,y_m,z_m,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n0.1,0,0,0,0,0,0,2\n0.2,0,0,0,0,0,0,\n")
    tr = read_pose_csv(f)
    assert list(tr.reason) == ["ok", "non_unit_quaternion", "missing"]
    f.write_text("t_s,x_m,y_m,z_m,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n0.1,0,0,0,0,0,x,1\n")
    with pytest.raises(OptivibError, match=r"c\.csv: line 3, column 7 \(qz\): expected a number, got 'x'"):
        read_pose_csv(f)
    f.write_text("t_s,x_m,y_m,z_m,qx,qy,qz,qw\n0.2,0,0,0,0,0,0,1\n0.1,0,0,0,0,0,0,1\n")
    with pytest.raises(OptivibError, match=r"c\.csv: line 3: time 0\.1 s out of order"):
        read_pose_csv(f)
    f.write_text("t_s,x_m,y_m,z_m\n0,0,0,0\n")
    with pytest.raises(OptivibError, match=r"c\.csv: line 1: expected orientation columns"):
        read_pose_csv(f)
    f.write_text("t_s,x_m,y_m,z_m,qx,qy,qz,qw\n")
    with pytest.raises(OptivibError, match=r"c\.csv: no poses found"):
        read_pose_csv(f)
    with pytest.raises(OptivibError, match=r"format='g2o': expected one of"):
        read_trajectory(f, format="g2o")


def test_pose_csv_quoted_cells_keep_fields_and_line_numbers(tmp_path):
    # a quoted reason may hold a separator or a line end: one field, and the lines after it keep their numbers
    f = tmp_path / "q.csv"
    f.write_text('t_s,x_m,y_m,z_m,qx,qy,qz,qw,valid,reason\n'
                 '0,0,0,0,0,0,0,1,1,ok\n'
                 '0.1,,,,,,,,0,"lost, then\nfound"\n'
                 '\n'
                 '0.2,1,2,3,0,0,0,1,1,ok\n')
    tr = read_pose_csv(f)
    assert list(tr.reason) == ["ok", "lost, then\nfound", "ok"]
    np.testing.assert_array_equal(tr.valid, [True, False, True])
    np.testing.assert_array_equal(tr.meta["line"], [2, 4, 6])
    np.testing.assert_allclose(tr.position_m[2], [1, 2, 3])
    f.write_text(f.read_text().replace("0.2,1,2,3", "0.2,1,y,3"))
    with pytest.raises(OptivibError, match=r"q\.csv: line 6, column 3 \(y_m\): expected a number, got 'y'"):
        read_pose_csv(f)


def test_pose_csv_first_bad_row_wins(tmp_path):
    f = tmp_path / "o.csv"
    head = "t_s,x_m,y_m,z_m,qx,qy,qz,qw,valid\n"
    # a row with an empty pose cell is missing: its other pose cells are not read
    f.write_text(head + "0,0,0,0,0,0,0,1,1\n0.1,x,,0,0,0,0,1,1\n0.2,0,0,0,0,0,0,1,0\n")
    tr = read_pose_csv(f)
    assert list(tr.reason) == ["ok", "missing", "invalid"]
    # the error is the first bad row's, whatever the column
    f.write_text(head + "0,0,0,0,0,0,0,1,1\n0.1,0,0,0,0,0,q,1,1\n0.2,0,0\nx,0,0,0,0,0,0,1,1\n")
    with pytest.raises(OptivibError, match=r"o\.csv: line 3, column 7 \(qz\): expected a number, got 'q'"):
        read_pose_csv(f)
    f.write_text(head + "0,0,0,0,0,0,0,1,1\n0.1,0,0\n0.2,0,0,0,0,0,q,1,1\n")
    with pytest.raises(OptivibError, match=r"o\.csv: line 3: expected 9 fields \(as the header\), got 3"):
        read_pose_csv(f)
    f.write_text(head + "0,0,0,0,0,0,0,1,1\n0.1,0,0,0,0,0,0,1,yes\n")
    with pytest.raises(OptivibError, match=r"o\.csv: line 3, column 9 \(valid\): expected a number, got 'yes'"):
        read_pose_csv(f)


def test_an_exactly_repeated_line_is_dropped_with_a_warning(tmp_path, caplog):
    """What published ground truth has (TUM RGB-D fr2/desk repeats a line): evaluators accept it, so do we."""
    f = tmp_path / "gt.txt"
    f.write_text("0 0 0 0 0 0 0 1\n0.1 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0 1\n0.2 2 2 3 0 0 0 1\n")
    with caplog.at_level("WARNING"):
        tr = read_tum(f)
    np.testing.assert_array_equal(tr.t_s, [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(tr.meta["line"], [1, 2, 4])
    np.testing.assert_array_equal(tr.position_m[1], [1, 2, 3])
    assert "gt.txt: 1 line repeating the previous one exactly (time and pose) dropped: line 3" in caplog.text



# -- EuRoC / ASL: the layout of state_groundtruth_estimate0/data.csv (17 columns), reproduced --------------
_EUROC_HEAD = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
               "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
               "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
               "b_a_RS_S_z [m s^-2]")


def test_euroc_ground_truth_is_read_with_ns_times_and_scalar_first_quaternions(tmp_path):
    tr0 = _traj(12)
    t_ns = 1403636579758555392 + np.arange(12, dtype=np.int64) * 5_000_000  # 200 Hz, ns since the epoch
    f = tmp_path / "data.csv"
    rows = [_EUROC_HEAD]
    for k in range(12):
        x, y, z = tr0.position_m[k]
        qx, qy, qz, qw = tr0.quat_xyzw[k]
        rows.append(f"{t_ns[k]},{x:.9f},{y:.9f},{z:.9f},{qw:.9f},{qx:.9f},{qy:.9f},{qz:.9f},"
                    + ",".join(["0.1"] * 9))
    f.write_text("\n".join(rows) + "\n")
    for tr in (read_euroc(f), read_trajectory(f)):
        assert tr.meta["format"] == "euroc" and tr.n == 12 and tr.valid.all()
        # the ns integers kept exactly, then s: float64 of 1.4e9 s steps by 0.24 us
        np.testing.assert_allclose(np.diff(tr.t_s), 0.005, atol=5e-7)
        assert tr.t_s[0] == pytest.approx(1403636579.758555392, abs=5e-7)
        np.testing.assert_allclose(tr.position_m, tr0.position_m, atol=ATOL)
        _same_rot(tr.quat_xyzw, tr0.quat_xyzw, 2e-9)


def test_euroc_position_only(tmp_path):
    f = tmp_path / "leica.csv"
    f.write_text("#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m]\n1000,1,2,3\n2000,1,2,4\n")
    tr = read_euroc(f)
    assert not tr.valid.any() and set(tr.reason) == {"no_orientation"}
    np.testing.assert_allclose(tr.t_s, [1e-6, 2e-6])


@pytest.mark.parametrize("text, match", [
    (_EUROC_HEAD + "\n1000,1,2,3,1,0,0,0\n", r"e\.csv: line 2: expected 17 fields \(as the header\), got 8"),
    ("#timestamp [ns], a, b\n1,2,3\n", r"e\.csv: line 1: expected position columns p_\*_x"),
    ("#time, p_x, p_y, p_z\n1,2,3,4\n", r"line 1: expected an EuRoC header"),
    ("#timestamp, p_x, p_y, p_z\n1.5e3,2,3,4\n", r"line 2, column 1 \(timestamp \[ns\]\): expected an integer"),
])
def test_euroc_bad_files(tmp_path, text, match):
    f = tmp_path / "e.csv"
    f.write_text(text)
    with pytest.raises(OptivibError, match=match):
        read_euroc(f)


def test_cli_format_choices_are_the_readers():
    from optivib.cli._fuse import FORMATS as CLI_FORMATS
    from optivib.pose._formats import FORMATS

    assert CLI_FORMATS == FORMATS
