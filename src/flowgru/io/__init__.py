"""File formats, below everything that reads or writes them: KITTI-style 16-bit depth PNGs
(:mod:`~flowgru.io.depth_png`), Middlebury ``.flo`` optical flow (:mod:`~flowgru.io.flo`) and
the PNG chunk check run before OpenCV decodes a PNG (:mod:`~flowgru.io.png_check`), and an input
file's bytes read with one error naming it (:mod:`~flowgru.io.reading`)."""
