"""What every tracker does with its frame stream: take the first frame, and say whether the stream was cut."""

from __future__ import annotations

from typing import Iterable, Iterator

import numpy as np

from .._errors import OptivibError


def first_frame(video: Iterable, source_name: str):
    """``(iterator over the remaining frames, first frame, its image, total frame count or None)``.

    Raises
    ------
    OptivibError
        No frames at all, or a first image that is not grey ``(h, w)``.
    """
    it: Iterator = iter(video)
    try:
        first = next(it)
    except StopIteration:
        raise OptivibError(f"{source_name}: no frames to track") from None
    img0 = np.asarray(first.image)
    if img0.ndim != 2:
        raise OptivibError(f"{source_name}: expected grey frames (h, w), got shape {img0.shape}")
    return it, first, img0, getattr(video, "n_frames", None)


def truncation(video) -> tuple[bool, str]:
    """Whether the video ended early, and the reader's message about it."""
    return bool(getattr(video, "truncated", False)), str(getattr(video, "truncation_message", "") or "")


def first_frames(first, img0: np.ndarray, it: Iterator, n: int) -> list[tuple[int, float, np.ndarray]]:
    """``(index, t_s, image)`` of the first ``n`` frames (fewer if the video is shorter), taken from ``it``."""
    buf = [(first.index, first.t_s, img0)]
    while len(buf) < max(int(n), 1):
        fr = next(it, None)
        if fr is None:
            break
        buf.append((fr.index, fr.t_s, np.asarray(fr.image)))
    return buf
