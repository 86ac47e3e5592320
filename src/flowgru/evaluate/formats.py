"""Reading other methods' depth outputs: per-frame files or one array per video.

Per frame, at ``PRED/<sequence.relative_path(frame)>`` with one of these extensions (one for
the whole sequence):

- ``.png``: single-channel uint16, value = prediction × ``png_scale`` (256: KITTI metres);
- ``.npy``: an H×W (or 1×H×W, 1×1×H×W) float array;
- ``.tif`` / ``.tiff``: a single-channel float32 TIFF (OpenCV's reader).

OpenEXR is not offered: the OpenCV build here has no EXR codec (convert to ``.npy``).

Per video (as Video Depth Anything writes ``NAME_depths.npz``): one T×H×W array for the
sequence, found at ``PRED/<rel_dir>.npz`` / ``.npy`` / ``_depths.npz`` or inside the folder
``PRED/<rel_dir>/`` as an ``*.npz`` / ``*.npy`` file not named like a frame (``0000000001.npy``
is a per-frame map); an ``.npz`` holds it under the key ``depths`` (or ``depth``,
``disparity``, or as its only array). Map ``i`` belongs to the sequence's ``i``-th frame; the
array must have exactly as many maps as the sequence frames.

A sequence's predictions are in one place and one format: two per-video files (``X.npz`` and
``X.npy``), a per-video file next to per-frame maps, or per-frame maps in two formats are
refused with one line naming both, never resolved by a precedence that would silently ignore
one of them. The one pair read is ``flowgru predict --npy``'s: ``.png`` and ``.npy`` of the
same frames that hold the same maps (the PNG the ``.npy`` rounded to 1/``png_scale``; first
and last frames compared), read as the exact ``.npy`` (:func:`pick_format`); a pair that
differs is refused.

Values are what the method outputs (``pred_kind``): ``depth``, ``disparity`` or
``inverse-depth`` (both the latter are proportional to 1/depth); ``to_depth`` converts.
"""

from __future__ import annotations

import os
import re
import string
from pathlib import Path

import numpy as np

from flowgru.arrays import check_image_header, check_real, load_npy, load_npz_member
from flowgru.errors import ConfigError, DataError
from flowgru.io.png_check import read_png_unchanged

PRED_KINDS = ("depth", "disparity", "inverse-depth")
FRAME_EXTENSIONS = (".png", ".npy", ".tif", ".tiff")
VIDEO_KEYS = ("depths", "depth", "disparity")
# the members of a per-video .npz to read, by what the predictions are; ``depths`` is Video
# Depth Anything's name, whatever its arrays hold (its relative models write disparity there)
KIND_KEYS = {
    "depth": ("depths", "depth"),
    "disparity": ("disparity", "disparities", "depths"),
    "inverse-depth": ("inverse_depth", "disparity", "disparities", "depths"),
}
# names that say the other kind: read under the wrong --pred-kind they score garbage
KIND_NAMES = {"depth": {"disparity", "disparities", "inverse_depth"}, "disparity": {"depth"}}
KIND_NAMES["inverse-depth"] = KIND_NAMES["disparity"]


def video_keys(path: Path, kind: str) -> tuple[str, ...]:
    """The members of the ``.npz`` ``path`` to read for predictions of ``kind``; DataError when
    it holds none of them but one named for the other kind (a ``disparity`` array scored as
    depth)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            names = {n.removesuffix(".npy") for n in z.namelist()}
    except (zipfile.BadZipFile, OSError):
        return VIDEO_KEYS  # named by the reader
    own = KIND_KEYS[check_kind(kind)]
    other = sorted(names & KIND_NAMES[kind])
    if other and not names & set(own):
        hint = "depth" if kind != "depth" else "disparity"
        raise DataError(
            f"{path}: holds {other[0]!r}, not an array of {kind}, and --pred-kind is {kind}: "
            f"give --pred-kind {hint}"
        )
    return own
    for other, keys in KIND_KEYS.items():
        found = sorted(names & set(keys))
        if other != kind and found:
            raise DataError(
                f"{path}: holds {found[0]!r}, an array of {other}, but --pred-kind is {kind}: "
                f"give --pred-kind {other}"
            )
    return own


def check_kind(kind: str) -> str:
    if kind not in PRED_KINDS:
        raise ConfigError(f"pred kind must be one of {', '.join(PRED_KINDS)}, got {kind!r}")
    return kind


def to_depth(values: np.ndarray, kind: str) -> np.ndarray:
    """Depth-like map from a method's raw output: as is for ``depth``; 1/x for disparity or
    inverse depth (0, meaning no depth, where x ≤ 0)."""
    values = np.asarray(values, dtype=np.float32)
    if check_kind(kind) == "depth":
        return values
    out = np.zeros_like(values)
    positive = values > 0
    out[positive] = 1.0 / values[positive]
    return out


def to_disparity(values: np.ndarray, kind: str) -> np.ndarray:
    """Disparity-like map (∝ 1/depth; 0 where there is no depth) from a raw output."""
    values = np.asarray(values, dtype=np.float32)
    if check_kind(kind) != "depth":
        return values
    out = np.zeros_like(values)
    positive = values > 0
    out[positive] = 1.0 / values[positive]
    return out


def read_map(path: Path, png_scale: float = 256.0) -> np.ndarray:
    """One per-frame prediction file as an H×W float32 array (DataError naming the file)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: prediction not found")
    ext = path.suffix.lower()
    if ext == ".npy":
        array = load_npy(path)  # header first: dtype, claimed size against the file
        while array.ndim > 2 and array.shape[0] == 1:  # 1×H×W, Monodepth2's 1×1×H×W
            array = array[0]
    elif ext in (".png", ".tif", ".tiff"):
        check_image_header(path, "prediction")
        # decoded from bytes (OpenCV's imread crashes on a path of non-UTF-8 bytes); a PNG's
        # chunks checked first: one line, no libpng's
        array = read_png_unchanged(path, "PNG" if ext == ".png" else "TIFF")
        if array is None:
            what = "PNG" if ext == ".png" else "TIFF"
            raise DataError(f"{path}: not a readable {what} (corrupt or truncated)")
        if ext == ".png":
            if array.ndim != 2 or array.dtype != np.uint16:
                raise DataError(
                    f"{path}: expected a single-channel uint16 PNG, got {array.dtype} with "
                    f"shape {array.shape}"
                )
            array = array.astype(np.float32) / np.float32(png_scale)
        elif not np.issubdtype(array.dtype, np.floating):  # raw integers taken as metres
            raise DataError(
                f"{path}: expected a float TIFF (depth in metres), got {array.dtype}; write "
                "float32 values, or integer maps as 16-bit PNGs (read with --png-scale)"
            )
    else:
        raise DataError(f"{path}: unsupported prediction format {ext!r}")
    if array.ndim != 2:
        raise DataError(f"{path}: expected one H×W map, got shape {array.shape}")
    check_real(array.dtype, str(path))  # strings, bools and complex are no depth
    return np.asarray(array, dtype=np.float32)


def read_video_array(path: Path, check_shape=None, pred_kind: str = "depth") -> np.ndarray:
    """The T×H×W array of a per-video file (``.npy`` memory-mapped, ``.npz`` loaded).
    ``check_shape(shape)`` sees the array's shape from its header first (before an ``.npz``
    member is inflated) and raises DataError to refuse it, e.g. for a count of maps that is
    not the sequence's."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        array = load_npy(path, mmap=True)
        if check_shape is not None:
            check_shape(tuple(array.shape))
    else:
        array = load_npz_member(path, video_keys(path, pred_kind), check_shape)
    check_real(array.dtype, str(path))
    if array.ndim == 4 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 3:
        raise DataError(f"{path}: expected a T×H×W array of depth maps, got shape {array.shape}")
    return array


def _file_names(folder: Path, cache: dict[Path, set[str]]) -> set[str]:
    """The names of the files in ``folder`` (empty if it is none), listed once."""
    if folder not in cache:
        try:
            cache[folder] = {e.name for e in os.scandir(folder) if e.is_file()}
        except (FileNotFoundError, NotADirectoryError):
            cache[folder] = set()
    return cache[folder]


def _frame_files(pred_dir: Path, sequence) -> dict[str, list[Path]]:
    """The per-frame prediction files of ``sequence`` under ``pred_dir``, by extension."""
    listed: dict[Path, set[str]] = {}
    found: dict[str, list[Path]] = {}
    for frame in sequence.frames:
        for ext in FRAME_EXTENSIONS:
            path = pred_dir / sequence.relative_path(frame, ext)
            if path.name in _file_names(path.parent, listed):
                found.setdefault(ext, []).append(path)
    return found


def _frame_like(sequence):
    """Predicate: a file stem that names a frame of ``sequence``'s layout (any frame number:
    a per-frame map, never a per-video array)."""
    pattern = "".join(
        re.escape(literal) + (r"\d+" if name is not None else "")
        for literal, name, _, _ in string.Formatter().parse(sequence.name_format)
    )
    stems = set((sequence.names or {}).values())
    return lambda stem: stem in stems or re.fullmatch(pattern, stem) is not None


def _video_files(pred_dir: Path, sequence) -> list[Path]:
    """The per-video array files of ``sequence``: ``PRED/<rel_dir>`` + ``.npz`` / ``.npy`` /
    ``_depths.npz`` (Video Depth Anything's name), and the ``*.npz`` / ``*.npy`` files inside
    the folder ``PRED/<rel_dir>/`` not named like a frame."""
    base = pred_dir / Path(sequence.rel_dir)
    found = [
        base.with_name(base.name + suffix)
        for suffix in (".npz", ".npy", "_depths.npz")
        if base.with_name(base.name + suffix).is_file()
    ]
    if base.is_dir():
        frame_like = _frame_like(sequence)
        found += sorted(
            p
            for p in base.iterdir()
            if p.suffix.lower() in (".npz", ".npy") and not frame_like(p.stem) and p.is_file()
        )
    return found


def unread_folders(pred_dir: Path, sequences, limit: int = 200_000) -> list[Path]:
    """The folders under ``pred_dir`` holding map files (per frame or per video) that belong to
    no sequence of the data: predictions of drives the data lacks, which evaluate never reads.
    At most ``limit`` entries are looked at (a warning, not a walk of a whole disk)."""
    known = [Path(seq.rel_dir).parts for seq in sequences]
    videos = {
        Path(*parts[:-1], parts[-1] + suffix)
        for parts in known
        if parts
        for suffix in (".npz", ".npy", "_depths.npz")
    }
    suffixes = {*FRAME_EXTENSIONS, ".npz"}
    unread: set[Path] = set()
    seen = 0
    for folder, dirs, files in os.walk(pred_dir):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        rel = Path(folder).relative_to(pred_dir)
        seen += len(dirs) + len(files)
        if any(rel.parts[: len(k)] == k for k in known):
            dirs.clear()  # a sequence's own folder: read by the plan
        elif any(
            Path(f).suffix.lower() in suffixes and rel / f not in videos and f[0] != "."
            for f in files
        ):
            unread.add(rel)
        if seen > limit:
            break
    return sorted(unread)


def same_maps(png: Path, npy: Path, png_scale: float = 256.0) -> bool:
    """Whether a depth PNG and an ``.npy`` hold the same map, the PNG as ``flowgru predict
    --npy`` writes it beside the ``.npy``: the float32 map rounded to 1/``png_scale`` and
    clipped to what 16 bits hold, a positive depth below one step written as one step (a
    prediction is never written as 0, "no depth")."""
    a, b = read_map(png, png_scale), read_map(npy, png_scale)
    if a.shape != b.shape:
        return False
    top, step = 65535 / png_scale, 1 / png_scale
    expected = np.clip(b, 0, top)
    expected = np.where((expected > 0) & (expected < step), step, expected)
    return bool(np.all(np.abs(a - expected) <= 0.5 / png_scale + 1e-6 * np.abs(expected)))


def pick_format(found: dict[str, list[Path]], png_scale: float, where: str) -> str:
    """The extension to read among per-frame maps in several formats: only ``flowgru predict
    --npy``'s pair, ``.png`` and ``.npy`` of the same frames holding the same maps (the first
    and last frames compared, :func:`same_maps`), is read, as the exact ``.npy``; any other
    mix is a DataError naming two of the files."""
    if len(found) == 1:
        return next(iter(found))
    (ext_a, paths_a), (ext_b, paths_b) = list(found.items())[:2]
    if set(found) == {".png", ".npy"}:
        png, npy = found[".png"], found[".npy"]
        if [p.stem for p in png] == [p.stem for p in npy]:
            ends = {0, len(png) - 1}
            if all(same_maps(png[i], npy[i], png_scale) for i in ends):
                return ".npy"
            raise DataError(
                f"{png[0].parent}: the .png and .npy maps of {where} differ (e.g. "
                f"{png[0].name} and {npy[0].name}, beyond the PNG's rounding at --png-scale "
                f"{png_scale:g}: is that the scale they were written at?), so either could be "
                "meant; keep one format in the folder"
            )
    raise DataError(
        f"{paths_a[0].parent}: per-frame predictions in two formats, {ext_a} and {ext_b} (e.g. "
        f"{paths_a[0].name} and {paths_b[0].name}), for {where}; keep one"
    )


_FRAME_WITH_SUFFIX = re.compile(r"(\d+)(_[A-Za-z]\w*)")  # 0000000000_disp: a map, renamed


def _find_predictions(
    pred_dir: Path, sequence, png_scale: float = 256.0
) -> tuple[Path | None, str]:
    """``(per-video file or None, per-frame extension)`` of ``sequence``'s predictions;
    DataError (one line, naming both) when they are in two places or formats."""
    frames = _frame_files(pred_dir, sequence)
    videos = _video_files(pred_dir, sequence)
    where = f"sequence {sequence.key}"
    suffixed = [v for v in videos if _FRAME_WITH_SUFFIX.fullmatch(v.stem)]
    if len(suffixed) > 1:  # Monodepth2's NNNNNNNNNN_disp.npy: per-frame maps, not videos
        match = _FRAME_WITH_SUFFIX.fullmatch(suffixed[0].stem)
        raise DataError(
            f"{suffixed[0]} and {len(suffixed) - 1} more: per-frame maps named with a suffix "
            f"({match[2]!r}); name each after its frame alone ({match[1]}{suffixed[0].suffix}, "
            "an H×W or 1×H×W array) for flowgru evaluate to read them"
        )
    if len(videos) > 1:
        raise DataError(
            f"{videos[0]} and {videos[1]}: two per-video prediction files for {where}; keep one"
        )
    if videos and frames:
        ext, paths = next(iter(frames.items()))
        raise DataError(
            f"{videos[0]} and {len(paths)} per-frame {ext} map(s) (first: {paths[0]}): two "
            f"predictions for {where}; keep one"
        )
    if not frames:
        return (videos[0] if videos else None), ".png"
    return None, pick_format(frames, png_scale, where)


class SequencePredictions:
    """Where one sequence's predictions are and how to read them (raw values, float32)."""

    def __init__(
        self, pred_dir: Path, sequence, png_scale: float = 256.0, pred_kind: str = "depth"
    ) -> None:
        self.pred_dir = Path(pred_dir)
        self.sequence = sequence
        self.png_scale = float(png_scale)
        self.pred_kind = pred_kind  # which member of a per-video .npz holds the maps
        self.video, self.ext = _find_predictions(self.pred_dir, sequence, self.png_scale)
        self._array: np.ndarray | None = None
        self._shape: tuple[int, int] | None = None
        self._shape_path: Path | None = None

    @property
    def format(self) -> str:
        if self.video is not None:
            return f"one array per video ({self.video.suffix})"
        return f"per-frame {self.ext}"

    def _frame_path(self, frame: int, ext: str) -> Path:
        return self.pred_dir / self.sequence.relative_path(frame, ext)

    def path(self, frame: int) -> Path:
        """The file holding ``frame``'s prediction (the per-video file for arrays)."""
        return self.video if self.video is not None else self._frame_path(frame, self.ext)

    def _video_array(self) -> np.ndarray:
        if self._array is None:
            count = len(self.sequence.frames)

            def check_count(shape: tuple[int, ...]) -> None:  # from the header, before data
                if len(shape) in (3, 4) and shape[0] != count:  # else: not T×H×W, said next
                    raise DataError(
                        f"{self.video}: holds {shape[0]} depth maps, sequence "
                        f"{self.sequence.key} has {count} frames; they must match one to one"
                    )

            self._array = read_video_array(self.video, check_count, self.pred_kind)
        return self._array

    def release(self) -> None:
        """Drop a per-video array read into memory (an ``.npz``: T×H×W, up to ~1 GB for 192
        ScanNet frames at 1296×968); the next ``read`` loads it again. Each pass over the
        sequences calls it when done with a sequence, so one video is held at a time."""
        self._array = None

    def exists(self, frame: int) -> bool:
        if self.video is not None:
            return frame in self.sequence.images
        return self._frame_path(frame, self.ext).is_file()

    def name(self, frame: int) -> str:
        if self.video is not None:
            return f"{self.video} [map {self.sequence.frames.index(frame)}]"
        return str(self.path(frame))

    def read(self, frame: int) -> np.ndarray:
        """The raw H×W map of ``frame``; every map of a sequence must have one size."""
        if self.video is not None:
            index = self.sequence.frames.index(frame)
            values = np.asarray(self._video_array()[index], dtype=np.float32)
        else:
            values = read_map(self.path(frame), self.png_scale)
        shape = tuple(values.shape)
        if self._shape is None:
            self._shape, self._shape_path = shape, self.name(frame)
        elif shape != self._shape:
            raise DataError(
                f"{self.name(frame)}: map is {shape[1]}x{shape[0]}, but {self._shape_path} of "
                f"the same sequence is {self._shape[1]}x{self._shape[0]} (mixed sizes)"
            )
        return values


def open_predictions(
    pred_dir: str | os.PathLike, sequence, png_scale: float = 256.0, pred_kind: str = "depth"
) -> SequencePredictions:
    if not png_scale > 0:
        raise ConfigError(f"png scale must be positive, got {png_scale}")
    return SequencePredictions(Path(pred_dir), sequence, png_scale, pred_kind)
