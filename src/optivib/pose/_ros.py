"""Pose trajectories from ROS recordings: ROS1 ``.bag``, ROS2 bag folders/``.db3``/``.mcap`` (via ``rosbags``).

Selected as ``PATH#TOPIC`` (:func:`optivib.io._rosbag.split_ros_spec`); for ``tf2_msgs/TFMessage`` topics (``/tf``,
``/tf_static``) as ``PATH#/tf:PARENT->CHILD``, the chain from ``PARENT`` to ``CHILD`` composed from the
transforms of the topic (and of ``/tf_static``, read too, when present), links in either direction.

Message types: ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped`` (the 6x6
covariance kept, reordered to optivib's ``(dp, dr)``: ROS orders it x, y, z, rot x, rot y, rot z, the
same), ``nav_msgs/Odometry`` (its pose and pose covariance), ``geometry_msgs/TransformStamped`` and
``tf2_msgs/TFMessage``.  Times are the header stamps (the sensor's clock), not the bag's receive times;
a message with a zero stamp takes the receive time.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ..io._rosbag import ros_messages, stamp_s
from ._trajectory import Trajectory

__all__ = ["read_ros_trajectory", "POSE_TYPES"]

log = logging.getLogger(__name__)

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage")


def _pose_of(msgtype: str, msg):
    """(position, quaternion xyzw, 6x6 covariance or None) of one pose message."""
    if msgtype == "geometry_msgs/msg/PoseStamped":
        p, cov = msg.pose, None
    elif msgtype in ("geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"):
        p, cov = msg.pose.pose, np.asarray(msg.pose.covariance, float).reshape(6, 6)
    else:  # TransformStamped
        tr = msg.transform
        return ([tr.translation.x, tr.translation.y, tr.translation.z],
                [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w], None)
    return ([p.position.x, p.position.y, p.position.z],
            [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w], cov)


def read_ros_trajectory(path, topic: str, *, chain: str | None = None, name: str | None = None,
                        frame: str | None = None) -> Trajectory:
    """Read the poses of ``topic`` in a ROS1/ROS2 bag (see the module docstring).

    Parameters
    ----------
    path : path-like
        ROS1 ``.bag``, ROS2 bag folder (with ``metadata.yaml``), ``.db3`` or ``.mcap``.
    topic : str
    chain : str, optional
        For TF topics: ``"PARENT->CHILD"``.
    name, frame : str, optional
        Trajectory name (default: the topic) and frame (default: the messages' ``frame_id``, or
        ``PARENT``).

    Raises
    ------
    OptivibError
        Topic absent (listing the bag's topics), unsupported type (naming it), a TF topic without a
        chain or with a chain that never connects (naming the frames the topic has), no message.
    """
    path = Path(path)
    msgtype, msgs, also = ros_messages(path, topic, POSE_TYPES, optional=("/tf_static",))
    if msgtype == "tf2_msgs/msg/TFMessage":
        if not chain or "->" not in chain:
            raise OptivibError(f"{path}#{topic}: a TF topic needs the chain, {path}#{topic}:PARENT->CHILD")
        return _tf_chain(path, topic, msgs + also.get("/tf_static", []), chain, name=name)
    if chain:
        raise OptivibError(f"{path}#{topic}:{chain}: a chain is only for TF topics; {topic} is {msgtype}")
    if not msgs:
        raise OptivibError(f"{path}#{topic}: no messages")
    t = np.array([stamp_s(m, tr) for tr, m in msgs])
    poses = [_pose_of(msgtype, m) for _, m in msgs]
    o = np.argsort(t, kind="stable")  # a bag holds the messages as they arrived: sorted by their stamps
    p_all = np.array([x[0] for x in poses], float)
    q_all = np.array([x[1] for x in poses], float)
    # the files' policy (read_trajectory): a message repeating another's stamp and pose is dropped with a
    # warning; the same stamp with another pose is an error naming both messages
    same_t = np.flatnonzero(np.diff(t[o]) == 0)
    if same_t.size:
        a, b = o[same_t], o[same_t + 1]
        other = ~(np.all(p_all[a] == p_all[b], axis=1) & np.all(q_all[a] == q_all[b], axis=1))
        if other.any():
            i, j = sorted((int(a[other][0]), int(b[other][0])))
            raise OptivibError(f"{path}#{topic}: messages {i + 1} and {j + 1} have the same header stamp "
                               f"{t[i]:.9f} s and different poses; expected one pose per time")
        log.warning("%s#%s: %d message%s repeating another's stamp and pose dropped", path, topic, same_t.size,
                    "s" if same_t.size > 1 else "")
        o = np.delete(o, same_t + 1)
    p, q = p_all[o], q_all[o]
    covs = [x[2] for x in poses]
    cov = None
    if covs[0] is not None:
        cov = np.array(covs)[o]
        if not np.any(cov):
            cov = None  # all zeros: the publisher did not fill it in
    fr = frame or (msgs[0][1].header.frame_id or "ros")
    tr = Trajectory.from_arrays(t[o], p, q, cov=cov, frame=fr, name=name or topic.strip("/").replace("/", "_"))
    return dataclasses.replace(tr, meta={"path": str(path), "format": "ros", "topic": topic, "msgtype": msgtype})


def _tf_chain(path: Path, topic: str, msgs, chain: str, *, name=None) -> Trajectory:
    """Compose ``PARENT->CHILD`` from the transforms ``msgs`` (those of ``topic`` and of /tf_static)."""
    from scipy.spatial.transform import Rotation

    from ._fusion import resample

    parent, _, child = (s.strip() for s in chain.partition("->"))
    edges: dict[tuple[str, str], list] = {}

    def add(batch):
        for t_recv, m in batch:
            for ts in m.transforms:
                e = (ts.header.frame_id.strip("/"), ts.child_frame_id.strip("/"))
                edges.setdefault(e, []).append((stamp_s(ts, t_recv), *_pose_of("geometry_msgs/msg/TransformStamped",
                                                                              ts)[:2]))

    add(msgs)
    # breadth-first search over the links, either direction
    adj: dict[str, list] = {}
    for a, b in edges:
        adj.setdefault(a, []).append((b, (a, b), False))
        adj.setdefault(b, []).append((a, (a, b), True))
    prev, todo = {parent: None}, [parent]
    while todo and child not in prev:
        f = todo.pop(0)
        for g, e, inv in adj.get(f, []):
            if g not in prev:
                prev[g] = (f, e, inv)
                todo.append(g)
    if child not in prev:
        frames = ", ".join(sorted({f for e in edges for f in e})) or "none"
        raise OptivibError(f"{path}#{topic}: no chain of transforms from {parent} to {child}; the frames are: "
                           f"{frames}")
    links = []
    f = child
    while prev[f] is not None:
        g, e, inv = prev[f]
        links.append((e, inv))
        f = g
    links.reverse()
    # the time base: the link with the most samples (the moving one); static ones are constant
    series = {}
    for e, _ in links:
        s = sorted(edges[e], key=lambda r: r[0])
        t = np.array([r[0] for r in s])
        keep = np.r_[True, np.diff(t) > 0]
        series[e] = Trajectory.from_arrays(t[keep], np.array([r[1] for r in s])[keep],
                                           np.array([r[2] for r in s])[keep])
    base = max(series.values(), key=lambda s: s.n).t_s
    R = Rotation.identity(base.size)
    p = np.zeros((base.size, 3))
    valid = np.ones(base.size, bool)
    for e, inv in links:
        s = series[e]
        if s.n == 1:  # a static link: constant
            pe, qe, ve = np.repeat(s.position_m, base.size, 0), np.repeat(s.quat_xyzw, base.size, 0), valid
        else:
            r = resample(s, base)
            pe, qe, ve = np.array(r.position_m), np.where(r.valid[:, None], r.quat_xyzw, [0, 0, 0, 1]), r.valid
        Re = Rotation.from_quat(qe)
        if inv:
            Re = Re.inv()
            pe = -Re.apply(pe)
        # T = T * T_e: p = p + R pe, R = R Re
        p = p + R.apply(np.where(ve[:, None], pe, 0.0))
        R = R * Re
        valid &= ve
    tr = Trajectory.from_arrays(base, p, R.as_quat(), valid=valid, frame=parent,
                                name=name or f"{parent}_to_{child}")
    return dataclasses.replace(tr, meta={"path": str(path), "format": "ros", "topic": topic, "chain": chain,
                                         "links": [f"{a}->{b}" + (" (inverted)" if inv else "")
                                                   for (a, b), inv in links]})
