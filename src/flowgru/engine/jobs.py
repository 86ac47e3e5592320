"""What ``flowgru predict`` streams, and where: input discovery (a video, an image folder, a
KITTI raw / synthetic / Cityscapes root or part of a KITTI root → ``StreamJob``s) and the
checks that keep outputs from landing on the inputs."""

from __future__ import annotations

import os
from pathlib import Path

from flowgru.engine.stream import StreamJob
from flowgru.errors import ConfigError, DataError


def parse_cameras(text: str) -> tuple[str, ...]:
    try:
        numbers = [int(t) for t in str(text).replace(" ", "").split(",") if t]
    except ValueError:
        raise ConfigError(f"--cameras must be numbers like 2,3, got {text!r}") from None
    if not numbers:
        raise ConfigError("--cameras is empty")
    return tuple(f"image_{n:02d}" for n in numbers)


def _sequence_job(sequence, fps: float | None):
    frames = list(sequence.frames)

    def read():
        for frame in frames:
            yield sequence.read_image(frame)

    return StreamJob(
        key=sequence.key,
        frames=read,
        rel_path=lambda i: Path(sequence.relative_path(frames[i], ".png")),
        count=len(frames),
        fps=fps,
        info={
            "kind": sequence.kind,
            "first_frame": frames[0],
            "files": [sequence.images[f] for f in frames],
            "size": sequence.size,
        },
    )


def _source_job(source, fps: float | None = None):
    return StreamJob(
        key=source.name,
        frames=lambda: iter(source),
        rel_path=lambda i: Path("depth", source.map_name(i) + ".png"),  # a frame's number
        count=source.frame_count,
        fps=fps or source.fps,
        info={
            "kind": "video" if source.path.is_file() else "folder",
            "files": list(getattr(source, "files", None) or [source.path]),
            "size": source.size,
            "gap": getattr(source, "gap", None),  # gaps in an image folder's numbers
        },
    )


def _kitti_ancestor(path: Path) -> tuple[Path, str] | None:
    """(root, key prefix) when ``path`` is a date, drive or camera folder inside a KITTI root."""
    from flowgru.data.kitti import is_kitti_root

    parts: list[str] = []
    current = path
    for _ in range(3):
        parts.insert(0, current.name)
        current = current.parent
        if current == current.parent:
            return None
        if is_kitti_root(current):
            prefix = "/".join(parts)
            if len(parts) == 3 and parts[2] == "data":
                return None
            return current, prefix
    return None


def discover_jobs(
    input_path: str | os.PathLike, cameras: tuple[str, ...], fps: float | None = None
) -> tuple[str, list]:
    """(input kind, jobs) for a video, an image folder, a data root or part of a KITTI root."""
    from flowgru.data.groundtruth import detect_layout, list_sequences
    from flowgru.data.naming import check_no_unread_images
    from flowgru.data.video import IMAGE_EXTENSIONS, check_not_also_images, open_frames

    path = Path(input_path)
    if not path.exists():
        raise DataError(f"{path}: input not found")
    if path.is_file():
        return "video", [_source_job(open_frames(path), fps)]
    if not os.access(path, os.R_OK | os.X_OK):
        raise DataError(f"{path}: folder is not readable")

    sequences = None
    kind = None
    try:
        layout = detect_layout(path)
    except DataError:
        layout = None
    if layout is not None:
        what = {"kitti": "a KITTI raw / synthetic root (DATE/DRIVE/image_0X/data)"}
        check_not_also_images(path, what.get(layout, "a Cityscapes root (leftImg8bit_sequence)"))
        sequences = list_sequences(path, gt="none") if layout == "kitti" else list_sequences(path)
        kind = f"{layout} root"
    else:
        has_images = any(
            p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file() for p in path.iterdir()
        )
        found = _kitti_ancestor(path.resolve())
        if found is not None and has_images:  # a drive folder with a stray preview.png
            level = ("date", "drive", "camera")[found[1].count("/")]
            check_not_also_images(path, f"a {level} folder of the KITTI root {found[0]}")
        if found is not None:
            root, prefix = found
            sequences = [
                s
                for s in list_sequences(root, gt="none")
                if s.key == prefix or s.key.startswith(prefix + "/")
            ]
            kind = "kitti " + ("date", "drive", "camera")[prefix.count("/")]
        elif has_images:
            return "folder", [_source_job(open_frames(path), fps)]
        else:
            check_no_unread_images(path, IMAGE_EXTENSIONS)  # a folder of .webp images
            raise DataError(
                f"{path}: not a video, an image folder, a KITTI raw / synthetic / Cityscapes "
                "root, or a date, drive or camera folder of a KITTI root"
            )
    if kind.startswith("kitti"):
        all_sequences = sequences
        sequences = [s for s in sequences if s.key.rsplit("/", 1)[-1] in cameras]
        if not sequences:
            found_cams = sorted({s.key.rsplit("/", 1)[-1] for s in all_sequences}) or ["none"]
            raise DataError(
                f"{path}: no sequences for cameras {', '.join(cameras)} "
                f"(found: {', '.join(found_cams)})"
            )
    if not sequences:
        raise DataError(f"{path}: holds no sequences")
    default_fps = 17.0 if kind.startswith("cityscapes") else 10.0
    return kind, [_sequence_job(s, fps or default_fps) for s in sequences]


# -- safety ----------------------------------------------------------------------------------
def check_out_folder(out: Path) -> None:
    """DataError when ``--out`` (or a folder above it) is a file, or cannot be written."""
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: --out exists and is not a folder")
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise DataError(f"{out}: --out lies under {parent}, which is a file")
            target = out if out.exists() else parent
            if not os.access(target, os.W_OK | os.X_OK):
                raise DataError(f"{target}: not writable (read-only or no permission)")
            break


def planned_outputs(
    jobs: list, npy: bool, video_paths: list[Path | None], out: Path | None = None
) -> list[Path]:
    """Every path (relative to --out) a prediction run writes: maps, markers, videos. A
    video whose length its header does not give plans as many maps as ``out`` holds."""
    from flowgru.engine.resume import PROGRESS_DIR, marker_path

    planned: list[Path] = [Path("summary.json"), Path(PROGRESS_DIR)]
    for job, video in zip(jobs, video_paths):
        count = job.count
        if count is None:
            count = 1 + last_map_index(out, job) if out is not None else 1
        for i in range(count):
            rel = Path(job.rel_path(i))
            planned.append(rel)
            if npy:
                planned.append(rel.with_suffix(".npy"))
        planned.append(marker_path(Path(), job.key))
        if video is not None:
            planned.append(video)
    return planned


def last_map_index(out: Path, job) -> int:
    """The highest frame index of a map ``job`` would write that ``out`` already holds."""
    folder = out / Path(job.rel_path(0)).parent
    if not folder.is_dir():
        return 0
    found = [int(p.stem) for p in folder.glob("[0-9]" * 10 + ".*")]
    return max(found, default=0)


def check_output_safe(
    out: Path, input_path: Path, jobs: list, planned: list[Path], extra_inputs=()
) -> None:
    """Refuse an --out that would write over or among the inputs (``flowgru.outputs``).

    ``--out`` and every folder the planned outputs land in (through symlinks) may not be,
    lie inside or contain the input, any input folder of a job, or ``extra_inputs``
    (``(label, path)``: the checkpoint, a cuts file).
    """
    from flowgru.outputs import check_disjoint

    first = ("folder" if input_path.is_dir() else "file", input_path)
    inputs: list[tuple[str, Path]] = [first]
    seen: set[Path] = set()
    for job in jobs:
        for p in job.info.get("files", []):
            if p.parent not in seen:
                seen.add(p.parent)
                inputs.append(("frames folder", p.parent))
    if input_path.is_file():
        inputs = [first]
    inputs += list(extra_inputs)
    outputs: list[tuple[str, Path]] = [("--out", out)]
    folders = {Path(rel).parent for rel in planned} | {Path(Path(rel).parts[0]) for rel in planned}
    outputs += [
        (f"--out's {rel.as_posix()}", out / rel) for rel in sorted(folders) if str(rel) != "."
    ]
    check_disjoint(outputs, inputs)


def check_dis_sizes(jobs: list, input_path: Path) -> None:
    """DataError naming the input when its frames are too small for DIS flow."""
    from flowgru.flow.backends import check_dis_size

    for job in jobs:
        h, w = job.info["size"]
        files = job.info.get("files") or [input_path]
        check_dis_size(h, w, what=f"{files[0]}: frames")
