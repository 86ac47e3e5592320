"""File formats, below everything that reads or writes them: KITTI-style 16-bit depth PNGs
(:mod:`~flowgru.io.depth_png`) and Middlebury ``.flo`` optical flow (:mod:`~flowgru.io.flo`)."""
