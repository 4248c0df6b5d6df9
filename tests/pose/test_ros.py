"""Pose trajectories from ROS1 / ROS2 / MCAP bags, written here with rosbags' own writers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib._errors import OptivibError
from optivib.pose import read_trajectory

rosbags = pytest.importorskip("rosbags", reason="ROS bags need rosbags (the 'ros' and 'test' extras)")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

T0 = 1_700_000_000  # s since the epoch
N = 50


def _truth(k):
    t = k * 0.02
    p = np.array([np.sin(t), 0.5 * np.cos(t), 0.1 * t])
    q = Rotation.from_euler("xyz", [0.1 * t, 0.2 * np.sin(t), 0.3 * t]).as_quat()
    return T0 + t, p, q


class _Msgs:
    def __init__(self, store):
        self.ts = get_typestore(store)
        self.T = self.ts.types
        self.ros1 = store == Stores.ROS1_NOETIC

    def header(self, t, frame):
        sec = int(np.floor(t))
        stamp = self.T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(self, p, q):
        T = self.T
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2],
                                                                                         w=q[3]))

    def transform(self, t, parent, child, p, q):
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                                              rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2],
                                                                                         w=q[3]))
        return T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child,
                                                       transform=tr)

    def ser(self, msg, typ):
        return self.ts.serialize_ros1(msg, typ) if self.ros1 else self.ts.serialize_cdr(msg, typ)


def _write(writer, m, items):
    """``items``: (topic, msgtype, [(t, msg)]) - written in time order of receipt (10 ms after the stamp)."""
    conns = {topic: writer.add_connection(topic, typ, typestore=m.ts) for topic, typ, _ in items}
    rows = sorted((t, topic, typ, msg) for topic, typ, msgs in items for t, msg in msgs)
    for t, topic, typ, msg in rows:
        writer.write(conns[topic], int(round((t + 0.01) * 1e9)), m.ser(msg, typ))


def test_ros1_pose_stamped_and_odometry_with_covariance(tmp_path):
    m = _Msgs(Stores.ROS1_NOETIC)
    T = m.T
    cov = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 3e-3])
    poses, odom = [], []
    for k in range(N):
        t, p, q = _truth(k)
        poses.append((t, T["geometry_msgs/msg/PoseStamped"](header=m.header(t, "map"), pose=m.pose(p, q))))
        pwc = T["geometry_msgs/msg/PoseWithCovariance"](pose=m.pose(p, q), covariance=cov.ravel())
        tw = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                               angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0)),
            covariance=np.zeros(36))
        odom.append((t, T["nav_msgs/msg/Odometry"](header=m.header(t, "odom"), child_frame_id="base", pose=pwc,
                                                   twist=tw)))
    bag = tmp_path / "run.bag"
    with Writer1(bag) as w:
        _write(w, m, [("/slam/pose", "geometry_msgs/msg/PoseStamped", poses),
                      ("/odom", "nav_msgs/msg/Odometry", odom)])
    tr = read_trajectory(f"{bag}#/slam/pose")
    truth = [_truth(k) for k in range(N)]
    # header stamps (not the receive times, 10 ms later), to the ns the stamp holds
    np.testing.assert_allclose(tr.t_s, [x[0] for x in truth], atol=2e-6)
    np.testing.assert_allclose(tr.position_m, [x[1] for x in truth], atol=1e-12)
    np.testing.assert_allclose(tr.quat_xyzw, [x[2] for x in truth], atol=1e-12)
    assert tr.frame == "map" and tr.meta["msgtype"] == "geometry_msgs/msg/PoseStamped"
    od = read_trajectory(f"{bag}#/odom")
    assert od.frame == "odom" and od.cov is not None
    np.testing.assert_allclose(od.cov[3], cov)


@pytest.mark.parametrize("plugin", ["SQLITE3", "MCAP"])
def test_ros2_tf_chain_composed_from_static_and_moving_links(tmp_path, plugin):
    """world -> base (static, /tf_static), base -> arm (moving), tool -> arm published the other way round:
    world->tool = T_wb T_ba T_ta^-1, against the same product computed here."""
    m = _Msgs(Stores.ROS2_HUMBLE)
    T = m.T
    p_wb, q_wb = np.array([1.0, 2.0, 0.5]), Rotation.from_euler("z", 30, degrees=True).as_quat()
    p_ta, q_ta = np.array([0.0, 0.0, -0.2]), Rotation.from_euler("x", 90, degrees=True).as_quat()
    static = [(T0 + 0.0, T["tf2_msgs/msg/TFMessage"](transforms=[m.transform(T0, "world", "base", p_wb, q_wb)]))]
    moving = []
    for k in range(N):
        t, p, q = _truth(k)
        moving.append((t, T["tf2_msgs/msg/TFMessage"](transforms=[m.transform(t, "base", "arm", p, q),
                                                                  m.transform(t, "tool", "arm", p_ta, q_ta)])))
    bag = tmp_path / "ros2"
    with Writer2(bag, version=9, storage_plugin=getattr(StoragePlugin, plugin)) as w:
        _write(w, m, [("/tf_static", "tf2_msgs/msg/TFMessage", static), ("/tf", "tf2_msgs/msg/TFMessage", moving)])
    tr = read_trajectory(f"{bag}#/tf:world->tool")
    assert tr.n == N and tr.valid.all() and tr.frame == "world"
    assert tr.meta["links"] == ["world->base", "base->arm", "tool->arm (inverted)"]
    Rwb, Rta = Rotation.from_quat(q_wb), Rotation.from_quat(q_ta)
    for k in (0, 17, N - 1):
        _, p, q = _truth(k)
        Rba = Rotation.from_quat(q)
        R = Rwb * Rba * Rta.inv()
        pos = p_wb + Rwb.apply(p + Rba.apply(-Rta.inv().apply(p_ta)))
        np.testing.assert_allclose(tr.position_m[k], pos, atol=1e-12)
        assert (Rotation.from_quat(tr.quat_xyzw[k]).inv() * R).magnitude() < 1e-12


def test_bad_bags_and_topics(tmp_path):
    m = _Msgs(Stores.ROS2_HUMBLE)
    T = m.T
    imu = T["sensor_msgs/msg/Imu"](header=m.header(T0, "imu"),
                                   orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
                                   orientation_covariance=np.zeros(9),
                                   angular_velocity=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                   angular_velocity_covariance=np.zeros(9),
                                   linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=9.8),
                                   linear_acceleration_covariance=np.zeros(9))
    tf = T["tf2_msgs/msg/TFMessage"](transforms=[m.transform(T0, "a", "b", [0, 0, 0], [0, 0, 0, 1])])
    bag = tmp_path / "b"
    with Writer2(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        _write(w, m, [("/imu", "sensor_msgs/msg/Imu", [(T0, imu)]), ("/tf", "tf2_msgs/msg/TFMessage", [(T0, tf)])])
    with pytest.raises(OptivibError, match=r"no topic /pose; the bag has: /imu \(sensor_msgs/msg/Imu\), /tf "):
        read_trajectory(f"{bag}#/pose")
    with pytest.raises(OptivibError, match=r"message type sensor_msgs/msg/Imu is not supported here"):
        read_trajectory(f"{bag}#/imu")
    with pytest.raises(OptivibError, match=r"no chain of transforms from a to c; the frames are: a, b"):
        read_trajectory(f"{bag}#/tf:a->c")
    with pytest.raises(OptivibError, match=r"a TF topic needs the chain"):
        read_trajectory(f"{bag}#/tf")
    with pytest.raises(OptivibError, match=r"expected PATH#/TOPIC"):
        read_trajectory(f"{bag}#pose")
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all" * 10)
    with pytest.raises(OptivibError, match=r"junk\.bag: cannot read it as a ROS bag"):
        read_trajectory(f"{tmp_path / 'junk.bag'}#/pose")


def test_imu_and_joint_states_from_a_bag_as_sensor_tables(tmp_path):
    """sensor_msgs/Imu and sensor_msgs/JointState read by read_sensor_table (what optivib imu / kinematics
    use): SI columns, header stamps; joint positions in rad."""
    from optivib.sensors import read_sensor_table

    m = _Msgs(Stores.ROS2_HUMBLE)
    T = m.T
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    imu, js = [], []
    for k in range(200):
        t = T0 + k / 200.0
        imu.append((t, T["sensor_msgs/msg/Imu"](
            header=m.header(t, "imu"), orientation=Q(x=0, y=0, z=0, w=1), orientation_covariance=np.zeros(9),
            angular_velocity=V3(x=0.0, y=0.01 * k, z=0.0), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V3(x=0.1, y=0.0, z=9.81 + np.sin(2 * np.pi * 5 * k / 200)),
            linear_acceleration_covariance=np.zeros(9))))
        js.append((t, T["sensor_msgs/msg/JointState"](header=m.header(t, ""), name=["slew", "boom"],
                                                      position=np.array([0.001 * k, -0.5]), velocity=np.zeros(2),
                                                      effort=np.zeros(2))))
    bag = tmp_path / "machine"
    with Writer2(bag, version=9) as w:
        _write(w, m, [("/imu", "sensor_msgs/msg/Imu", imu), ("/joint_states", "sensor_msgs/msg/JointState", js)])
    tab = read_sensor_table(f"{bag}#/imu", kind="imu")
    # seconds since the epoch in float64 step by 2.4e-7 s (ulp of 1.7e9): 5e-5 of a 5 ms interval
    assert tab.fs_hz == pytest.approx(200.0, rel=1e-4) and len(tab) == 200
    assert tab.units["acc_z_m_s2"] == "m/s2" and tab.units["gyro_y_rad_s"] == "rad/s"
    np.testing.assert_allclose(tab.column("acc_z_m_s2")[50], 9.81 + np.sin(2 * np.pi * 5 * 50 / 200), atol=1e-12)
    np.testing.assert_allclose(tab.column("gyro_y_rad_s")[10], 0.1, atol=1e-12)
    enc = read_sensor_table(f"{bag}#/joint_states", kind="encoder")
    assert list(enc.channels) == ["slew", "boom"] and enc.units["slew"] == "rad"
    np.testing.assert_allclose(enc.column("slew")[100], 0.1, atol=1e-12)
    with pytest.raises(OptivibError, match=r"no topic /imu0; the bag has: /imu \(sensor_msgs/msg/Imu\)"):
        read_sensor_table(f"{bag}#/imu0", kind="imu")


def test_euroc_imu_csv_as_a_sensor_table(tmp_path):
    """EuRoC's imu0/data.csv as published: ns time stamps, w_RS_S_* in rad/s, a_RS_S_* in m/s^2."""
    from optivib.sensors import read_sensor_table

    f = tmp_path / "data.csv"
    rows = ["#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],"
            "a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"]
    t0 = 1403636579758555392
    for k in range(100):
        rows.append(f"{t0 + k * 5_000_000},-0.099134701513277898,0.14730578886832138,0.02722713633111154,"
                    f"8.1476917083333333,-0.37592158333333331,{-2.4026292499999999 + 0.001 * k}")
    f.write_text("\n".join(rows) + "\n")
    tab = read_sensor_table(f, kind="imu")
    assert list(tab.channels) == ["gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s", "acc_x_m_s2", "acc_y_m_s2",
                                  "acc_z_m_s2"]
    # the ns kept exactly, then float64 s since the epoch: 2.4e-7 s steps, 5e-5 of the 5 ms interval
    assert tab.fs_hz == pytest.approx(200.0, rel=1e-4) and tab.jitter < 1e-4
    assert tab.t_s[0] == pytest.approx(1403636579.758555392, abs=3e-7)
    np.testing.assert_allclose(tab.column("acc_z_m_s2")[10], -2.39262925, atol=1e-12)
    rows[5] = rows[5].replace(str(t0 + 4 * 5_000_000), "1.4e18", 1)  # a float where the ns integer belongs
    f.write_text("\n".join(rows) + "\n")
    with pytest.raises(OptivibError, match=r"data\.csv line 6: column '#timestamp \[ns\]': expected an "
                                           r"integer time stamp in ns, got '1\.4e18'$"):
        read_sensor_table(f, kind="imu")


def test_optivib_fuse_reads_topics_of_a_bag(tmp_path, capsys):
    """``optivib fuse BAG#/est --reference BAG#/gt``: the command line takes the topics directly."""
    from optivib.cli.main import main

    m = _Msgs(Stores.ROS2_HUMBLE)
    T = m.T
    rng = np.random.default_rng(9)
    gt, est = [], []
    for k in range(N):
        t, p, q = _truth(k)
        gt.append((t, T["geometry_msgs/msg/PoseStamped"](header=m.header(t, "world"), pose=m.pose(p, q))))
        dq = Rotation.from_rotvec(rng.normal(scale=1e-3, size=3))
        est.append((t, T["geometry_msgs/msg/PoseStamped"](
            header=m.header(t, "world"), pose=m.pose(p + rng.normal(scale=1e-3, size=3),
                                                     (dq * Rotation.from_quat(q)).as_quat()))))
    with Writer2(tmp_path / "run", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        _write(w, m, [("/gt", "geometry_msgs/msg/PoseStamped", gt), ("/est", "geometry_msgs/msg/PoseStamped", est)])
    bag = tmp_path / "run"
    out = tmp_path / "out"
    assert main(["fuse", f"{bag}#/est", "--reference", f"{bag}#/gt", "-o", str(out)]) == 0, capsys.readouterr().err
    import json

    ev = json.loads((out / "errors.json").read_text())["evaluation"]
    assert ev[0]["name"] == "est" and ev[0]["pairs"] == N
    # APE of 1 mm per axis noise: the norm, sqrt(3) mm, within 30 % (50 samples)
    assert ev[0]["ape"]["translation_m"]["rmse"] == pytest.approx(np.sqrt(3) * 1e-3, rel=0.3)


def test_optivib_kinematics_reads_joint_states_from_a_bag(tmp_path, capsys):
    """``optivib kinematics BAG#/joint_states --model concrete-pump``: the joint positions (rad, header stamps)
    through the D-H chain, the same TCP as the chain's own forward kinematics; a bag joint missing from
    the model's list is a one-line error naming the joints."""
    from optivib.cli.main import main
    from optivib.kinematics import load_model

    chain = load_model("concrete-pump")
    m = _Msgs(Stores.ROS1_NOETIC)
    T = m.T
    q = np.array([[0.2 + 0.001 * k, 0.5, -0.4 + 0.002 * k, -0.3] for k in range(100)])
    js = [(T0 + k / 100.0, T["sensor_msgs/msg/JointState"](header=m.header(T0 + k / 100.0, ""),
                                                           name=list(chain.joint_names), position=q[k],
                                                           velocity=np.zeros(4), effort=np.zeros(4)))
          for k in range(100)]
    bag = tmp_path / "boom.bag"
    with Writer1(bag) as w:
        _write(w, m, [("/joint_states", "sensor_msgs/msg/JointState", js)])
    out = tmp_path / "tcp" / "tcp.csv"
    assert main(["-q", "kinematics", f"{bag}#/joint_states", "--model", "concrete-pump", "-o", str(out)]) == 0, \
        capsys.readouterr().err
    rows = np.genfromtxt(out, delimiter=",", names=True)
    tcp_mm = chain.fk(q).position_m * 1e3  # the same angles through the chain itself
    # the CSV holds 12 significant digits (1e-7 mm on a 30 m boom): nothing else may differ
    np.testing.assert_allclose(rows["X_mm"], tcp_mm[:, 0], atol=1e-6)
    np.testing.assert_allclose(rows["Z_mm"], tcp_mm[:, 2], atol=1e-6)
    np.testing.assert_allclose(np.diff(rows["t_s"]), 0.01, atol=1e-6)
    assert main(["kinematics", f"{bag}#/joint_states", "--model", "crane-6dof", "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "rotation" in err and "crane-6dof" in err, err


def test_repeated_stamps_follow_the_files_policy(tmp_path, caplog):
    """As in the trajectory files: a message repeating another's stamp and pose is dropped with a warning;
    the same stamp with another pose is an error naming both messages (their order in the bag)."""
    import logging

    m = _Msgs(Stores.ROS1_NOETIC)
    T = m.T

    def bag_with(extra_pose):
        msgs = []
        for k in range(N):
            t, p, q = _truth(k)
            msgs.append((t, p, q))
            if k == 10:
                msgs.append((t, p if extra_pose is None else extra_pose, q))
        path = tmp_path / f"dup{'' if extra_pose is None else '-other'}.bag"
        with Writer1(path) as w:
            c = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=m.ts)
            for i, (t, p, q) in enumerate(msgs):
                msg = T["geometry_msgs/msg/PoseStamped"](header=m.header(t, "map"), pose=m.pose(p, q))
                w.write(c, int(round((t + 0.01) * 1e9)) + i, m.ser(msg, "geometry_msgs/msg/PoseStamped"))
        return path

    with caplog.at_level(logging.WARNING):
        tr = read_trajectory(f"{bag_with(None)}#/pose")
    assert tr.n == N and "1 message repeating another's stamp and pose dropped" in caplog.text
    np.testing.assert_allclose(tr.position_m, [_truth(k)[1] for k in range(N)], atol=1e-12)
    with pytest.raises(OptivibError, match=r"#/pose: messages 11 and 12 have the same header stamp .* and different "
                                           r"poses; expected one pose per time$"):
        read_trajectory(f"{bag_with(np.array([9.0, 9.0, 9.0]))}#/pose")
