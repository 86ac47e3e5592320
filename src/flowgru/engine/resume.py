"""Resuming ``flowgru predict``: a per-sequence progress marker records the frames written, the
settings and model, and a digest of the input; a re-run skips a sequence only when all of them
match and every output exists (``--force`` recomputes)."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path

from flowgru.atomic import write_text

PROGRESS_DIR = ".flowgru_progress"


def input_identity(files: list[Path]) -> str:
    """Digest of a job's input: every file's path and its whole content (SHA-256 in 1 MiB
    blocks). Another input under the same names, a frame replaced or two frames swapped gets
    another digest, so a re-run recomputes instead of trusting outputs made from something
    else; a copy with new mtimes does not. Reading every frame costs about a millisecond per
    megabyte, little next to the network's time per frame."""
    h = hashlib.sha256()
    for path in files:
        h.update(os.fsencode(path.resolve()) + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        h.update(b"\n")
    return h.hexdigest()[:32]


def marker_path(out: Path, key: str) -> Path:
    """``OUT/.flowgru_progress/KEY.json`` (``/`` as ``__``); a key too long for a file name
    (a 255-character folder name) is shortened and made unique by its digest."""
    name = key.replace("/", "__")
    if len(os.fsencode(name)) > 200:  # fsencode: a name of non-UTF-8 bytes too
        digest = hashlib.sha256(os.fsencode(key)).hexdigest()[:16]
        name = os.fsdecode(os.fsencode(name)[:120]) + "-" + digest
    return out / PROGRESS_DIR / (name + ".json")


def _outputs(out: Path, job, count: int, npy: bool) -> list[Path]:
    paths = []
    for i in range(count):
        rel = job.rel_path(i)
        paths.append(out / rel)
        if npy:
            paths.append((out / rel).with_suffix(".npy"))
    return paths


def completed_frames(out: Path, job, settings: dict, npy: bool, video: Path | None) -> int | None:
    """Frames of ``job`` already completed with these ``settings`` (None: recompute it)."""
    marker = marker_path(out, job.key)
    try:
        data = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if data.get("settings") != settings or not isinstance(data.get("frames"), int):
        return None
    if data.get("input") != input_identity(job.info["files"]):
        return None
    exact_count = job.count is not None and job.info.get("kind") != "video"
    if exact_count and data["frames"] != job.count:
        return None
    if video is not None and not video.is_file():
        return None
    if not all(p.is_file() for p in _outputs(out, job, data["frames"], npy)):
        return None
    return data["frames"]


def maps_folder(job) -> str:
    """The folder (relative to ``--out``) ``job``'s maps go to: ``depth`` for every video and
    image folder, the sequence's own folder for a KITTI / synthetic / Cityscapes root."""
    return Path(job.rel_path(0)).parent.as_posix()


def _marker_folder(path: Path, data: dict) -> str:
    """The maps folder a marker's sequence wrote; markers of an older flowgru do not say it:
    a root's sequence keys name their folder (``DATE__DRIVE__image_02``), others wrote
    ``depth``."""
    if isinstance(data.get("outputs"), str):
        return data["outputs"]
    return path.stem.replace("__", "/") if "__" in path.stem else "depth"


def _markers(out: Path) -> Iterator[tuple[Path, dict, str]]:
    """Every readable progress marker in ``out``: its path, its content and its maps folder
    (unreadable ones are skipped: nothing is trusted or removed on their word)."""
    for path in sorted((out / PROGRESS_DIR).glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict):
            yield path, data, _marker_folder(path, data)


def drop_markers_of_folder(out: Path, job) -> list[Path]:
    """Before ``job`` writes its maps: remove the progress markers of *other* inputs whose maps
    lie in the same folder (another video or image folder predicted into the same --out): their
    maps are being replaced, so a later re-run of that input must recompute, not skip."""
    folder, own = maps_folder(job), marker_path(out, job.key)
    dropped = []
    for path, _, maps in _markers(out):
        if path != own and maps == folder:
            path.unlink(missing_ok=True)
            dropped.append(path)
    return dropped


def map_names(job, count: int) -> set[str]:
    """The file names of ``job``'s first ``count`` maps (``.png`` and ``.npy``) in its folder."""
    names = {Path(job.rel_path(i)).name for i in range(count)}
    return names | {Path(n).with_suffix(".npy").name for n in names}


def recorded_maps(out: Path, job) -> tuple[set[str], bool]:
    """The map files predict's markers (any input's) say it wrote in ``job``'s maps folder,
    and whether one of them is a run of unknown length killed midway (any map-named file
    there may then be predict's). An older flowgru's marker without names wrote maps
    ``0..frames-1``. Files of other names, or not recorded, are the user's."""
    folder, names, unknown = maps_folder(job), set(), False
    for _, data, maps in _markers(out):
        if maps != folder:
            continue
        written = data.get("written")
        if isinstance(written, list):
            names |= {str(n) for n in written}
        elif isinstance(data.get("frames"), int):
            names |= {f"{i:010d}{ext}" for i in range(data["frames"]) for ext in (".png", ".npy")}
        unknown |= data.get("written") == "unknown"
    return names, unknown


def begin_marker(out: Path, job, known: set[str]) -> None:
    """Before ``job``'s maps are written: a pending marker (no frame count, so never taken for
    a finished run) naming every map of predict's in the folder, earlier runs' (``known``)
    and this run's planned ones, so that a run killed midway still lets its re-run tell
    predict's maps from files of the user's."""
    planned = map_names(job, job.count) if job.count is not None else None
    written = sorted(known | planned) if planned is not None else "unknown"
    marker = {"frames": None, "outputs": maps_folder(job), "written": written}
    write_text(marker_path(out, job.key), json.dumps(marker, indent=1))


def recorded_video(out: Path, job) -> str | None:
    """The video (relative to ``--out``) ``job``'s last finished run wrote, where its marker
    says (``depth.mp4`` for one sequence, ``videos/KEY.mp4`` among several)."""
    try:
        data = json.loads(marker_path(out, job.key).read_text())
    except (OSError, ValueError):
        return None
    video = data.get("video") if isinstance(data, dict) else None
    if not isinstance(video, str) or Path(video).is_absolute() or ".." in Path(video).parts:
        return None  # a marker edited to name a file outside --out: nothing of predict's
    return video


def write_marker(out: Path, job, frames: int, settings: dict, video: str | None = None) -> None:
    """Record that ``job`` completed ``frames`` frames with ``settings`` into its maps folder,
    with the names of the maps it wrote and its video (relative to ``out``), atomically."""
    marker = {
        "frames": frames,
        "settings": settings,
        "input": input_identity(job.info["files"]),
        "outputs": maps_folder(job),
        "written": sorted(map_names(job, frames)),
        "video": video,
    }
    write_text(marker_path(out, job.key), json.dumps(marker, indent=1))


def mixed_runs(out: Path) -> str | None:
    """What to say when ``out`` holds finished sequences predicted with different models or
    settings (an earlier run's drives beside this run's; the video's own settings aside, they
    change no map): their maps would be scored as one method."""
    groups: dict[str, tuple[dict, list[str]]] = {}
    for _, data, maps in _markers(out):
        settings = data.get("settings")
        if isinstance(data.get("frames"), int) and isinstance(settings, dict):
            shaping = {k: v for k, v in settings.items() if k != "video"}
            groups.setdefault(json.dumps(shaping, sort_keys=True), (shaping, []))[1].append(maps)
    if len(groups) < 2:
        return None
    (a, in_a), (b, in_b) = list(groups.values())[:2]
    return (
        f"{out}: holds sequences predicted with {len(groups)} different models or settings "
        f"(e.g. {in_a[0]} by checkpoint {a.get('checkpoint', '?')}, {in_b[0]} by checkpoint "
        f"{b.get('checkpoint', '?')}): scored together they are no one method's; predict each "
        "method into its own --out"
    )
