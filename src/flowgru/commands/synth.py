"""``flowgru synth``: render procedural drives in the KITTI raw layout with full ground truth."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from flowgru.errors import ConfigError
from flowgru.size import parse_size


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--out", required=True, type=Path, help="output root (KITTI raw layout)")
    p.add_argument("--drives", type=int, default=1, help="number of drives (default 1)")
    p.add_argument("--frames", type=int, default=100, help="frames per drive (default 100)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the first drive; drive i uses seed+i"
    )
    p.add_argument("--size", default="1242x375", help="image size WxH (default 1242x375)")
    p.set_defaults(func=run)
    return p


MAX_DRIVES = 100_000
# what a frame takes on disk at least: the Velodyne scan (~2 MB measured at 416x128) and,
# per pixel, the RGB and depth PNGs and the ground-truth flow
FRAME_BYTES = 1_000_000
PIXEL_BYTES = 13


def _check_disk(out: Path, drives: int, frames: int, width: int, height: int) -> None:
    """Refuse, before any work, drives that cannot fit on the disk of ``out`` (a lower
    bound of what they take; drives already complete there count too, so it is strict)."""
    import shutil

    from flowgru.outputs import show

    need = drives * frames * (FRAME_BYTES + PIXEL_BYTES * width * height)
    folder = out
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
        read_only = bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):  # no statvfs (Windows): the write names the problem
        return
    if read_only:  # its free space says nothing then
        raise ConfigError(f"{show(folder)}: the file system is read-only; choose another --out")
    if need > free:
        raise ConfigError(
            f"{show(out)}: {drives} drive(s) of {frames} frames at {width}x{height} need at "
            f"least {_size(need)}, and its disk has {_size(free)} free: render "
            "fewer drives or frames, or choose another --out"
        )


def _size(n: int) -> str:
    """Bytes as GB, or MB below a GB ("need 0.0 GB, disk has 0.0 GB free" said nothing)."""
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


def run(args: argparse.Namespace) -> int:
    size = parse_size(args.size, minimum=16, maximum=8192, what="--size")
    if size is None:
        raise ConfigError("--size must be WIDTHxHEIGHT (e.g. 1242x375)")
    width, height = size
    if not 1 <= args.drives <= MAX_DRIVES:
        raise ConfigError(f"--drives must be between 1 and {MAX_DRIVES}, got {args.drives}")
    if not 1 <= args.frames <= 1_000_000:  # the drive's poses are made at once
        raise ConfigError(f"--frames must be between 1 and 1000000, got {args.frames}")
    if args.seed < 0:
        raise ConfigError(f"--seed must be non-negative, got {args.seed}")
    from tqdm import tqdm

    from flowgru.data.synthetic import writer
    from flowgru.data.synthetic.render import Intrinsics
    from flowgru.outputs import synth_folder

    intr = Intrinsics.kitti(width, height)
    out = Path(args.out)
    _check_disk(out, args.drives, args.frames, width, height)
    synth_folder(out, writer.DATE)  # refuses a DATE folder flowgru did not write
    writer.write_calib(out, intr)
    written = skipped = 0
    for i in range(args.drives):
        seed = args.seed + i
        with tqdm(total=args.frames, desc=writer.drive_name(seed), unit="frame") as bar:
            if writer.write_drive(out, seed, args.frames, intr, progress=bar.update):
                written += 1
            else:
                skipped += 1
    print(f"{written} drive(s) written, {skipped} already complete, in {out / writer.DATE}")
    return 0
