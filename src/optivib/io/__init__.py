"""Input and output: video and image-sequence readers, atomic file output."""

from ._atomic import atomic_path, atomic_write, check_output_dir, ensure_output_dir
from ._video import (IMAGE_SUFFIXES, Frame, FrameIndex, VideoSource, decoder_threads_beside_tracking, frame_index,
                     natural_sort_key, open_video)

__all__ = ["atomic_path", "atomic_write", "check_output_dir", "ensure_output_dir",
           "Frame", "FrameIndex", "VideoSource", "frame_index", "decoder_threads_beside_tracking", "open_video", "IMAGE_SUFFIXES",
           "natural_sort_key"]
