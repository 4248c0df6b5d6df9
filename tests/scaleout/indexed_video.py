"""Recordings whose frames carry their own index (for the scale-out tests: no frame missing or repeated)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

BITS = 12          # frame index written as 12 black/white blocks along the top rows
BLOCK_PX = 16


def stamp_index(image: np.ndarray, k: int) -> np.ndarray:
    """``image`` with frame number ``k`` written into its top 16 rows (far from the marker)."""
    out = image.copy()
    for b in range(BITS):
        out[:BLOCK_PX, b * BLOCK_PX:(b + 1) * BLOCK_PX] = 235 if (k >> b) & 1 else 16
    return out


def read_index(image: np.ndarray) -> int:
    """The frame number :func:`stamp_index` wrote (the block centres survive H.264 at crf 18)."""
    return sum(int(image[BLOCK_PX // 2, b * BLOCK_PX + BLOCK_PX // 2] > 128) << b for b in range(BITS))


def write_indexed_h264(scene, path, *, gop: int = 25, b_frames: int = 2, crf: int = 18, hidden=()) -> None:
    """Encode ``scene`` as H.264 (key frame every ``gop`` frames, ``b_frames`` B-frames: frames are
    decoded out of order) with each frame's index stamped in; frames in ``hidden`` have the marker
    covered by a flat grey plate."""
    import av

    h, w = scene.image_shape
    hidden = set(hidden)
    with av.open(str(path), "w") as c:
        st = c.add_stream("libx264", rate=Fraction(int(scene.fps_hz)))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        # no extra key frames at scene cuts (an occlusion is one): key frames every `gop` frames exactly
        st.options = {"preset": "veryfast", "g": str(gop), "bf": str(b_frames), "crf": str(crf), "sc_threshold": "0"}
        chroma = np.full((h // 2, w), 128, np.uint8)
        for k in range(scene.n_frames):
            img = scene.render(k)
            if k in hidden:
                img = img.copy()
                img[BLOCK_PX + 2:, :] = 110
            img = stamp_index(img, k)
            f = av.VideoFrame.from_ndarray(np.concatenate([img, chroma]), format="yuv420p")
            f.pts = k
            f.time_base = Fraction(1) / Fraction(int(scene.fps_hz))
            for p in st.encode(f):
                c.mux(p)
        for p in st.encode():
            c.mux(p)
