"""``flowgru import-tf``: the authors' TensorFlow checkpoint → a ``.safetensors`` model file."""

from __future__ import annotations

import argparse

from flowgru.commands import add_command
from flowgru.model.config import RECURRENCES

EPILOG = """\
CKPT is a checkpoint prefix (.../model.ckpt), its .index file, or a folder holding one (or a
TensorFlow 'checkpoint' file). Every release variable is mapped onto the 'official' network
(5,703,805 parameters); optimizer slots are skipped; a missing, unknown or wrongly shaped
variable is refused and nothing is written. No TensorFlow is needed.
The file records the config, the release's numerics and the recurrence, so that
  flowgru predict VIDEO --checkpoint FILE.safetensors
runs it like any other model. See docs/pretrained.md.
"""


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = add_command(subparsers, name, help_text, EPILOG)
    p.add_argument("ckpt", metavar="CKPT", help="TensorFlow checkpoint prefix or folder")
    p.add_argument("--out", required=True, metavar="FILE.safetensors", help="file to write")
    p.add_argument(
        "--recurrence",
        choices=RECURRENCES,
        default="release_test",
        help="recurrence recorded in the file (default release_test: the release's test.py "
        "pairing, which produced the published numbers)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --out file that flowgru import-tf did not write (default: "
        "refused; its own earlier output is replaced)",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from flowgru.errors import ConfigError
    from flowgru.model.network import FlowGRU
    from flowgru.outputs import prepare_files
    from flowgru.tfimport.bundle import TFCheckpoint, resolve_prefix
    from flowgru.tfimport.release import read_release_state, release_config
    from flowgru.weights import save_weights

    out = Path(args.out)
    if out.suffix != ".safetensors":
        raise ConfigError(f"{out}: --out must end in .safetensors")
    prefix = resolve_prefix(args.ckpt)
    ckpt = TFCheckpoint(prefix)
    shards = [ckpt.shard_path(i) for i in range(ckpt.num_shards)]
    inputs = [("checkpoint", p) for p in [ckpt.index_path, *shards]]
    # also removes a killed run's temporary files; a file flowgru import-tf did not write there
    # is refused
    files = prepare_files([("--out", out)], inputs, "import-tf", args.overwrite)
    try:
        state, skipped = read_release_state(prefix)
        model = FlowGRU(release_config(args.recurrence))
        model.load_state_dict(state, strict=True)
        extra = {"flowgru_source": f"tensorflow checkpoint {prefix.name}"}
        save_weights(out, model, extra=extra)
    finally:
        files.record()  # what this run wrote: its re-run may replace it
    params = sum(v.numel() for v in state.values())
    print(
        f"wrote {out}: {len(state)} release variables, {params:,} parameters "
        f"(skipped {len(skipped)} optimizer/step variables), recurrence {args.recurrence}"
    )
    return 0
