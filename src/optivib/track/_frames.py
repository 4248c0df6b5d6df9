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
