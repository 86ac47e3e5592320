"""Frame names are read in natural order everywhere: ``2.png`` before ``10.png``."""

from __future__ import annotations

import random

import cv2
import numpy as np

from flowgru.data.naming import natural_key, natural_sorted
from flowgru.data.video import open_folder


def test_natural_key_orders_numbers_as_numbers():
    names = [f"{i}.png" for i in range(12)]
    shuffled = names[:]
    random.Random(0).shuffle(shuffled)
    assert natural_sorted(shuffled) == names
    assert sorted(names) != names  # string order would be wrong
    assert natural_sorted(["frame10.png", "frame9.png", "Frame2.png"]) == [
        "Frame2.png",
        "frame9.png",
        "frame10.png",
    ]
    # zero-padded names keep their order; equal numbers with other padding stay distinct
    assert natural_sorted(["0000000010.png", "0000000002.png"]) == [
        "0000000002.png",
        "0000000010.png",
    ]
    assert natural_key("01.png") != natural_key("1.png")


def test_image_folder_reads_frames_in_natural_order(tmp_path):
    # each frame's pixels hold its own number, so the order read is visible
    for i in range(12):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((4, 4, 3), i, np.uint8))
    source = open_folder(tmp_path)
    assert [p.name for p in source.files] == [f"{i}.png" for i in range(12)]
    assert [int(frame[0, 0, 0]) for frame in source] == list(range(12))
