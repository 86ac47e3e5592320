"""The ``flowgru`` command line: one sub-command per job.

Each sub-command lives in its own module under ``flowgru.commands`` and provides
``register(subparsers)`` (adds its parser, sets ``func``) so that this file stays a table.
Modules are imported only for the command that runs, keeping start-up fast.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys

from flowgru.errors import FlowGRUError

# command name -> (module under flowgru.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "synthesise a drive, run the bundled models, write video, plot and table"),
    "synth": ("synth", "render synthetic drives in the KITTI raw layout"),
    "flow": ("flow", "precompute and cache backward optical flow for a data root"),
    "train": ("train", "train a model from a YAML config (single process or torchrun)"),
    "predict": ("predict", "stream depth for a video, image folder, KITTI or synthetic root"),
    "evaluate": ("evaluate", "Eigen accuracy metrics and TDT of any method's predictions"),
    "stabilize": ("stabilize", "remove flicker from any per-frame depth sequence (causal)"),
    "bench": ("bench", "speed and memory figures"),
    "export": ("export", "export one model step with explicit state to ONNX"),
    "import-tf": ("import_tf", "convert the authors' TensorFlow checkpoint to .safetensors"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flowgru",
        description="Temporally consistent depth from monocular video with flow-guided memory "
        "units (FlowGRU, Eom, Park, Ham, IEEE T-ITS).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        try:
            mod = importlib.import_module(f"flowgru.commands.{module}")
        except ModuleNotFoundError as exc:
            if exc.name != f"flowgru.commands.{module}":
                raise
            p = sub.add_parser(name, help=f"{help_text} (not available in this build)")
            p.set_defaults(func=_unavailable(name))
            continue
        mod.register(sub, name, help_text)
    return parser


def _unavailable(name: str):
    def run(args: argparse.Namespace) -> int:
        print(f"flowgru {name}: this command is not available in this build", file=sys.stderr)
        return 2

    return run


def os_error_message(exc: OSError) -> str:
    """``PATH: problem`` for an operating-system error (one line, no errno jargon)."""
    problem = exc.strerror or str(exc) or type(exc).__name__
    hint = {
        errno.ENOSPC: " (the disk is full: free space or write elsewhere)",
        errno.EROFS: " (the file system is read-only: write elsewhere)",
        errno.EACCES: " (no permission: write elsewhere or fix the permissions)",
        errno.EDQUOT: " (disk quota exceeded)",
    }.get(exc.errno or 0, "")
    where = exc.filename if exc.filename is not None else "output"
    other = f" -> {exc.filename2}" if exc.filename2 is not None else ""
    return f"{where}{other}: {problem}{hint}".replace("\n", " ")


def one_line(message: str) -> str:
    """``message`` as one printable line: control characters (a newline or an escape in a
    file name) are shown escaped, so a name can never split or forge an error line."""
    if message.isprintable():
        return message
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(first if first in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if not argv else 2
    try:
        return int(args.func(args) or 0)
    except FlowGRUError as exc:
        print(f"flowgru {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return 1
    except OSError as exc:  # a read-only or full disk, a path through a file, ...
        print(f"flowgru {args.command}: error: {one_line(os_error_message(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"flowgru {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an allocation that failed past the memory estimate
        from flowgru.errors import out_of_memory

        detail = out_of_memory(exc)
        if detail is None:
            raise
        print(
            f"flowgru {args.command}: error: ran out of memory ({one_line(detail)}): the run "
            "needs more than this process may allocate: give smaller sizes, batch or crop",
            file=sys.stderr,
        )
        return 1
    finally:
        from flowgru.folder_lock import release_locks

        release_locks()  # the output folders this command locked
