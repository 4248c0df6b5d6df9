"""ROS recordings (ROS1 ``.bag``, ROS2 bag folders, ``.db3``, ``.mcap``) through ``rosbags``: what the pose
and sensor readers share - the ``PATH#TOPIC`` selector, opening a bag, a topic's messages, header stamps."""

from __future__ import annotations

from pathlib import Path

from .._errors import OptivibError

__all__ = ["split_ros_spec", "ros_messages", "stamp_s"]

_ROS_SUFFIXES = (".bag", ".db3", ".mcap")


def split_ros_spec(spec) -> tuple[Path, str, str | None] | None:
    """``PATH#TOPIC[:PARENT->CHILD]`` as ``(path, topic, chain)``; None when ``spec`` is not one (no ``#``
    after an existing bag file or ROS2 bag folder)."""
    s = str(spec)
    if "#" not in s:
        return None
    path, _, rest = s.partition("#")
    p = Path(path)
    if not (p.suffix.lower() in _ROS_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())):
        return None
    topic, _, chain = rest.partition(":")
    if not topic.startswith("/"):
        raise OptivibError(f"{spec}: expected PATH#/TOPIC (a topic name starts with '/'), got topic {topic!r}")
    return p, topic, chain or None


def _open(path: Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - the extra is installed in the tests
        raise OptivibError(f"{path}: reading ROS bags needs the rosbags package (pip install 'optivib[ros]')") \
            from None
    if not path.exists():
        raise OptivibError(f"{path}: no such file or folder")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # rosbags raises its own per-format errors
        raise OptivibError(f"{path}: cannot read it as a ROS bag ({type(e).__name__}: {e})") from None
    return reader


def ros_messages(path, topic: str, types, *, optional: tuple[str, ...] = ()):
    """``(msgtype, [(receive time ns, message), ...], {other: [...]})``: the messages of ``topic`` in the bag
    at ``path``, and in the same pass those of each ``optional`` topic (an empty list when the bag has none).

    Raises
    ------
    OptivibError
        The topic is not in the bag (listing those it has), or its type is not one of ``types``.
    """
    path = Path(path)
    reader = _open(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})) or "none"
            raise OptivibError(f"{path}: no topic {topic}; the bag has: {have}")
        msgtype = conns[0].msgtype
        if msgtype not in types:
            raise OptivibError(f"{path}#{topic}: message type {msgtype} is not supported here; expected one of "
                               f"{', '.join(types)}")
        extra = [c for c in reader.connections if c.topic in optional and c.topic != topic]
        msgs, others = [], {t: [] for t in optional if t != topic}
        for c, t, raw in reader.messages(connections=conns + extra):
            (msgs if c.topic == topic else others[c.topic]).append((t, reader.deserialize(raw, c.msgtype)))
        return msgtype, msgs, others
    finally:
        reader.close()


def stamp_s(msg, t_recv_ns: int) -> float:
    """The header stamp of ``msg``, s; the receive time when the stamp is zero."""
    st = msg.header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return (ns if ns else t_recv_ns) * 1e-9
