"""The one output-safety rule of every ``flowgru`` command that writes (docs/reliability.md).

1. **Outputs and inputs are disjoint** (:func:`check_disjoint`): before any work, every output
   path is resolved (symlinks, ``..``, letter case on a case-insensitive file system) and an
   output that *is* an input, *lies inside* an input folder or *contains* an input (is an
   ancestor of it) is refused with one line naming both. Reports, tables, plots and ONNX files
   are outputs like any other; two outputs may not be one file either.
2. **Nothing foreign is replaced** (:class:`OutputFolder`): an output folder holds a marker,
   ``.flowgru_outputs.json``, mapping the entries (relative paths) flowgru created there to
   the command that created them. A planned output that already exists may be replaced only
   when it lies under an entry the same command created; anything else (a user's file,
   another command's output) is never replaced or deleted: the run is refused before any
   work. New outputs are written beside unrelated files. A named output *file*
   (``evaluate --table``, ``export --onnx``) is listed in its folder's marker with the SHA-256
   of what was written (:class:`OutputFiles`): one that exists is replaced only when the same
   command wrote it and it is unchanged since, or with ``--overwrite``.
3. **One orphan pattern**: every temporary file is ``.NAME.flowgru-XXXXXXXX.part[.EXT]``
   (:mod:`flowgru.atomic`); :meth:`OutputFolder.remove_orphans` and
   :func:`remove_file_orphans` delete those of a killed run, and only under what flowgru owns.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path, PurePosixPath

from flowgru.errors import ConfigError

MARKER = ".flowgru_outputs.json"

PathLike = str | os.PathLike


def show(path: object) -> str:
    """``path`` as text for a one-line message: control characters (a newline in a folder
    name) escaped, everything else as is."""
    text = str(path)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


# -- resolving -------------------------------------------------------------------------------
def real_path(path: PathLike) -> Path:
    """``path`` absolute, through every symlink and ``..`` (missing tails kept as written)."""
    return Path(os.path.realpath(os.path.abspath(os.path.expanduser(os.fspath(path)))))


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def case_insensitive(folder: Path) -> bool:
    """True when the file system holding ``folder`` ignores letter case (macOS, Windows).

    Probed on the nearest existing folder whose name has letters: its other-case spelling
    names the same folder on such a file system.
    """
    probe = _nearest_existing(folder)
    while probe != probe.parent:
        other = probe.parent / probe.name.swapcase()
        if other.name != probe.name:
            try:
                return other.exists() and os.path.samefile(other, probe)
            except OSError:
                return False
        probe = probe.parent
    return False


def _key(path: Path, fold: bool) -> tuple[str, ...]:
    parts = path.parts
    return tuple(p.casefold() for p in parts) if fold else parts


def _relation(out: Path, inp: Path, fold: bool) -> str | None:
    a, b = _key(out, fold), _key(inp, fold)
    if a == b:
        return "is"
    if a[: len(b)] == b:
        return "lies inside"
    if b[: len(a)] == a:
        return "contains"
    return None


Named = Sequence[tuple[str, PathLike | None]]


def check_disjoint(
    outputs: Named, inputs: Named, *, allow_inside: Iterable[tuple[str, str]] = ()
) -> None:
    """ConfigError when an output is, lies inside or contains an input, or two outputs are one.

    ``outputs`` and ``inputs`` are ``(label, path)`` pairs (``None`` paths are skipped); a
    label is the option (``--out``) or what the input is (``the checkpoint``).
    ``allow_inside`` holds ``(output label, input label)`` pairs where an output inside that
    input is by design (``flow``'s cache inside its data root).
    """
    allowed = set(allow_inside)
    outs = [(label, Path(p), real_path(p)) for label, p in outputs if p is not None]
    ins = [(label, Path(p), real_path(p)) for label, p in inputs if p is not None]
    fold = any(case_insensitive(r) for _, _, r in outs)
    for label, shown, resolved in outs:
        for in_label, in_shown, in_resolved in ins:
            rel = _relation(resolved, in_resolved, fold)
            if rel is None or (rel == "lies inside" and (label, in_label) in allowed):
                continue
            raise ConfigError(
                f"{show(shown)}: {label} {rel} the input {in_label} {show(in_shown)}; "
                "outputs may not be, lie inside or contain an input: choose another path"
            )
    for i, (label, shown, resolved) in enumerate(outs):
        for other_label, _, other in outs[i + 1 :]:
            if _key(resolved, fold) == _key(other, fold):
                raise ConfigError(
                    f"{show(shown)}: {label} and {other_label} are the same file; give each "
                    "output its own path"
                )


# -- ownership of output folders ------------------------------------------------------------
def _rel(path: PathLike) -> str:
    rel = PurePosixPath(Path(path).as_posix())
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"planned output {path} is not a path inside the output folder")
    return str(rel)


class OutputFolder:
    """An output folder and what flowgru created in it (its ``.flowgru_outputs.json``).

    ``claim(planned)`` (before any work): every planned path (relative to the folder) that
    exists must lie under an entry flowgru created, else ConfigError names it; the topmost
    missing part of each planned path is recorded as created. ``legacy(folder)`` may say that
    a folder without a marker was written by an older flowgru (it is then owned whole).
    """

    def __init__(
        self,
        folder: PathLike,
        flag: str = "--out",
        command: str = "",
        legacy: Callable[[Path], bool | list[str]] | None = None,
        lock: bool = True,
    ) -> None:
        self.folder = Path(folder)
        self.flag = flag
        self.command = command
        self.lock = lock  # held from the claim to the process's end: one writer at a time
        if self.folder.is_symlink() and not self.folder.exists():
            raise ConfigError(
                f"{show(self.folder)}: {flag} is a symbolic link to "
                f"{show(os.readlink(self.folder))}, which does not exist: create that folder "
                f"or choose another {flag}"
            )
        self.existed = self.folder.exists()
        self.entries: dict[str, str] = {}  # every entry flowgru created here -> its command
        self.digests: dict[str, str] = {}  # a named output file -> SHA-256 of what was written
        self.whole = False
        self._new_marker = False
        self._added: set[str] = set()
        marker = self.folder / MARKER
        if marker.is_file():
            try:
                data = json.loads(marker.read_text(encoding="utf-8"))
                by = str(data.get("by", "")).removeprefix("flowgru").strip()
                listed = data.get("created", [])
                pairs = listed.items() if isinstance(listed, dict) else ((e, by) for e in listed)
                self.entries = {_rel(e): str(c) for e, c in pairs}
                digests = data.get("sha256", {})
                self.digests = {_rel(e): str(d) for e, d in digests.items()}
            except (OSError, ValueError, TypeError, AttributeError):
                raise ConfigError(
                    f"{show(marker)}: unreadable record of what flowgru wrote in "
                    f"{show(self.folder)}; delete it only if flowgru made the folder"
                ) from None
        elif self.existed and legacy is not None:
            found = legacy(self.folder)  # True: the whole folder; names: those entries
            if found is True:
                self.whole = True
            elif found:
                self.entries = {_rel(e): command for e in found}
        # what this command may replace: the entries it created (another command's are not
        # its own: stabilize never replaces the maps predict wrote into the same folder)
        self.created = {e for e, c in self.entries.items() if not command or c == command}

    def owns(self, rel: PathLike) -> bool:
        """True when the planned path ``rel`` lies under (or is) an entry flowgru created."""
        if self.whole:
            return True
        parts = PurePosixPath(_rel(rel)).parts
        # each of its heads looked up: a marker may list thousands of files
        return any("/".join(parts[:n]) in self.created for n in range(1, len(parts) + 1))

    def claim(self, planned: Iterable[PathLike], write: bool = True) -> None:
        """Refuse a planned output that exists and is not flowgru's; record the new ones."""
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"{show(self.folder)}: {self.flag} exists and is not a folder")
        self._take_lock()
        known: dict[str, bool] = {}

        def exists(rel: str) -> bool:
            if rel not in known:
                known[rel] = os.path.lexists(self.folder / rel)
            return known[rel]

        for item in planned:
            rel = _rel(item)
            parts = PurePosixPath(rel).parts
            for depth in range(1, len(parts) + 1):
                head = "/".join(parts[:depth])
                if not exists(head):
                    if self.whole or not self.owns(head):  # whole: a legacy folder's
                        self._added.add(head)
                    break
                if self.owns(head):
                    if self.whole and head not in self.created:
                        self._added.add(head)  # a legacy folder's entry: recorded from now on
                    break
                if depth == len(parts) or not os.path.isdir(self.folder / head):
                    other = self._writer(head)
                    raise ConfigError(
                        f"{show(self.folder / head)}: already exists and was not written by "
                        f"flowgru{' ' + self.command if self.command else ''}"
                        f"{f' (flowgru {other} wrote it)' if other else ''}; it is never "
                        f"replaced: move it or choose another {self.flag}"
                    )
        if write:
            self.record()

    def _writer(self, rel: str) -> str | None:
        """The command that created ``rel`` (or a folder above it) here, if recorded."""
        parts = PurePosixPath(rel).parts
        for n in range(1, len(parts) + 1):
            found = self.entries.get("/".join(parts[:n]))
            if found:
                return found
        return None

    def record(self) -> None:
        """Write the marker with every entry claimed so far (atomically)."""
        from flowgru.atomic import write_text

        if not self._added and (self.folder / MARKER).is_file():
            return
        self.hold()  # locked before the marker is written: another writer's is never replaced
        self._new_marker = not (self.folder / MARKER).exists()
        self.created |= self._added
        self.entries.update(dict.fromkeys(self._added, self.command))
        self._added = set()
        created = {entry: self.entries[entry] for entry in sorted(self.entries)}
        data: dict = {"by": f"flowgru {self.command}".strip(), "created": created}
        if self.digests:
            data["sha256"] = {entry: self.digests[entry] for entry in sorted(self.digests)}
        write_text(self.folder / MARKER, json.dumps(data, indent=1) + "\n")

    def hold(self) -> None:
        """Make the folder (if absent) and lock it now, for a command whose claim writes
        nothing yet (train: ``prepare_run_dir`` decides first what the folder holds): a second
        flowgru into the same folder is refused here, before either writes a file."""
        self.folder.mkdir(parents=True, exist_ok=True)
        self._take_lock()

    def _take_lock(self) -> None:
        """An exclusive lock on the folder (``flock`` on its descriptor; nothing is written),
        kept until :func:`release_locks` or the process ends: a second flowgru writing into
        the same folder at the same time is refused in one line instead of mixing its outputs
        with this one's."""
        if self.lock and self.folder.is_dir():
            from flowgru.folder_lock import take_folder_lock

            take_folder_lock(self.folder, self.flag)

    def record_file(self, name: str, digest: str) -> None:
        """Record the output file ``name`` (in this folder) as this command's, with the
        SHA-256 of what it wrote."""
        name = _rel(name)
        self.entries[name] = self.command
        self.created.add(name)
        self.digests[name] = digest
        self._added.add(name)
        self.record()

    def rollback(self) -> None:
        """After a failed run: remove the marker if this run wrote it and nothing it lists
        exists, and the folder itself if this run created it and it is empty."""
        marker = self.folder / MARKER
        if self._new_marker and not any((self.folder / e).exists() for e in self.created):
            marker.unlink(missing_ok=True)
        if not self.existed:
            try:
                self.folder.rmdir()
            except OSError:
                pass

    def remove_orphans(self) -> list[Path]:
        """Temporary files of a killed run, only under entries flowgru created."""
        from flowgru.atomic import part_target, remove_orphans

        removed: list[Path] = []
        if not self.folder.is_dir():
            return removed
        if self.whole:
            return remove_orphans(self.folder)
        for entry in sorted(self.created):
            path = self.folder / entry
            if path.is_dir() and not path.is_symlink():
                removed += remove_orphans(path)
        # top-level temporary files of an owned name (.summary.json.flowgru-XXXXXXXX.part)
        for path in self.folder.glob(".*.part*"):
            if part_target(path) in self.created | {MARKER}:
                path.unlink(missing_ok=True)
                removed.append(path)
        return removed


def remove_file_orphans(path: PathLike) -> list[Path]:
    """Delete the temporary files (``.NAME.flowgru-XXXXXXXX.part*``) a killed write of ``path``
    left."""
    from flowgru.atomic import part_target

    path = Path(path)
    removed = []
    if not path.parent.is_dir():
        return removed
    for tmp in path.parent.glob(f".{_glob_escape(path.name)}.*.part*"):
        if part_target(tmp) == path.name and tmp.is_file():
            try:
                tmp.unlink()
            except OSError:
                continue
            removed.append(tmp)
    return removed


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[]" else c for c in name)


def prepare_files(
    outputs: Named, inputs: Named, command: str = "", overwrite: bool = False
) -> OutputFiles:
    """Before any work, for named output files (``--out m.json``, ``--onnx``): each can be
    written as a file (:func:`flowgru.atomic.check_output_file`), none is, lies inside or
    contains an input, no two are one file, and none that exists is replaced unless flowgru
    ``command`` wrote it (and it is unchanged since) or ``overwrite`` (:class:`OutputFiles`);
    the temporary files a killed write of any of them left are removed. Call
    :meth:`OutputFiles.record` when the command ends (``finally``)."""
    from flowgru.atomic import check_output_file

    for label, path in outputs:
        check_output_file(path, label)
    check_disjoint(outputs, inputs)
    files = OutputFiles(outputs, command, overwrite)
    files.claim()
    for _, path in outputs:
        if path is not None:
            remove_file_orphans(path)
    return files


OVERWRITE = "--overwrite"


def file_digest(path: PathLike) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _identity(path: Path) -> tuple[int, int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


class OutputFiles:
    """The output files a command names (``evaluate --table``, ``export --onnx``, ``bench
    --json``): one that exists is replaced only when the same flowgru command wrote it (its
    folder's ``.flowgru_outputs.json`` lists it, with the SHA-256 of what was written, and it
    still holds that) or with ``--overwrite``; anything else (a user's ``thesis.md``, another
    command's output, a file edited since) is refused before any work. :meth:`record`, when
    the command ends, lists each file this run wrote in its folder's marker."""

    def __init__(self, outputs: Named, command: str, overwrite: bool = False) -> None:
        self.items = [(label, Path(p)) for label, p in outputs if p is not None]
        self.command, self.overwrite = command, overwrite
        self.before: dict[Path, tuple[int, int, int] | None] = {}

    def claim(self) -> None:
        for label, path in self.items:
            self.before[path] = _identity(path)
            folder = OutputFolder(path.parent, command=self.command)  # a damaged marker: error
            if self.overwrite or not os.path.lexists(path):
                continue
            problem = self._problem(path, folder)
            if problem is not None:
                other = label if label.startswith("--") and " " not in label else "path"
                raise ConfigError(
                    f"{show(path)}: {label} {problem}; it is not replaced: move it, choose "
                    f"another {other}, or pass {OVERWRITE} to replace it"
                )

    def _problem(self, path: Path, folder: OutputFolder) -> str | None:
        writer = folder.entries.get(path.name)
        by = f"flowgru {self.command}".strip()
        if path.is_symlink() or not path.is_file():
            return "already exists and is no file flowgru wrote"
        if writer is None:
            return f"already exists and was not written by {by}"
        if self.command and writer != self.command:
            return f"already exists and was written by flowgru {writer}, not {by}"
        digest = folder.digests.get(path.name)
        if digest is not None and digest != file_digest(path):
            return f"was changed since {by} wrote it"
        return None

    def record(self) -> None:
        """Each named output this run wrote (new, or replaced since :meth:`claim`) is listed
        in its folder's marker with the SHA-256 of its content; a run that failed midway
        records what it did write, so its re-run replaces it."""
        for _, path in self.items:
            if not path.is_file() or path.is_symlink():
                continue
            if _identity(path) == self.before.get(path):
                continue  # not written by this run
            try:
                OutputFolder(path.parent, command=self.command).record_file(
                    path.name, file_digest(path)
                )
            except (OSError, ConfigError) as exc:  # the output is written, its record is not
                reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
                logging.getLogger(__name__).warning(
                    "%s: written, but its record in %s could not be (%s): a re-run will "
                    "take it for a file of yours and need %s to replace it",
                    show(path),
                    show(path.parent / MARKER),
                    reason,
                    OVERWRITE,
                )


# -- the commands' output sets ---------------------------------------------------------------
DEMO_OUTPUTS = ("data", "pred", "demo.mp4", "tdt.png", "metrics.md", "metrics.json")


def demo_folder(out: PathLike, models: Iterable[PathLike]) -> OutputFolder:
    """``flowgru demo``'s --out: its entries are flowgru's or new; not the bundled ``models``."""
    out = Path(out)
    check_disjoint([("--out", out)], [("bundled model", Path(p)) for p in models])
    owned = OutputFolder(
        out,
        "--out",
        "demo",
        legacy=lambda f: all((f / n).exists() for n in ("data", "pred", "metrics.json")),
    )
    owned.claim(DEMO_OUTPUTS)
    owned.remove_orphans()  # a killed demo's temporary files
    return owned


def synth_folder(out: PathLike, date: str) -> OutputFolder:
    """``flowgru synth``'s --out: the ``DATE`` folder is flowgru's (its drives and
    calibration) or new; other entries of the root are left alone."""
    out = Path(out)

    def legacy(folder: Path) -> list[str]:
        calib = folder / date / "calib_cam_to_cam.txt"
        try:
            ours = calib.read_text()[:32].startswith("calib_time: 01-Jan-2000")
        except (OSError, UnicodeDecodeError):
            ours = False
        return [date] if ours else []

    owned = OutputFolder(out, "--out", "synth", legacy=legacy)
    owned.claim([date])
    owned.remove_orphans()  # a killed run's temporary files, under DATE only
    return owned
