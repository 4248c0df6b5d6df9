"""A real stream sender for the monitoring tests: a ``.npy`` stack of grey frames, H.264 in MPEG-TS (or
pushed over RTSP to a listening receiver, for ``rtsp://``), to a URL.

Run as ``python _sender.py FRAMES.npy URL --fps 50 [--gop 10] [--crf 16] [--wait-for-go]``; paced at the
frame rate (like a camera), it stops after the last frame (or when the receiver is gone).  An RTSP
receiver that is not listening yet is retried for up to 10 s.  ``--wait-for-go``: once the output is
open, print ``ready`` and send the first frame only when a line arrives on stdin (a test then starts the
clock of a receiver's idle stop when the sender is warm, not while Python imports).
"""

import argparse
import sys
import time

import av
import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("npy")
    ap.add_argument("url")
    ap.add_argument("--fps", type=float, default=50.0)
    ap.add_argument("--gop", type=int, default=10)
    ap.add_argument("--crf", type=int, default=16)
    ap.add_argument("--wait-for-go", action="store_true")
    args = ap.parse_args()
    frames = np.load(args.npy)
    rtsp = args.url.startswith("rtsp://")
    deadline = time.monotonic() + 10
    while True:
        try:
            out = av.open(args.url, "w", format="rtsp" if rtsp else "mpegts",
                          options={"rtsp_transport": "tcp"} if rtsp else {})
            break
        except av.FFmpegError:
            if not rtsp or time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    st = out.add_stream("libx264", rate=int(round(args.fps)))
    st.width, st.height = frames.shape[2], frames.shape[1]
    st.pix_fmt = "yuv420p"
    st.options = {"crf": str(args.crf), "preset": "ultrafast", "tune": "zerolatency", "g": str(args.gop),
                  "keyint_min": str(args.gop)}
    if args.wait_for_go:
        print("ready", flush=True)
        sys.stdin.readline()
    t0 = time.monotonic()
    try:
        for i, im in enumerate(frames):
            delay = t0 + i / args.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format="gray").reformat(format="yuv420p")
            vf.pts = i
            for pkt in st.encode(vf):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    except (BrokenPipeError, ConnectionError, av.FFmpegError):
        return 0
    finally:
        try:
            out.close()
        except Exception:  # noqa: BLE001 - the receiver may be gone
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
