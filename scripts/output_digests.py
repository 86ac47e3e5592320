"""SHA-256 of the depth maps the models produce: the check that a refactor changed no output.

    python scripts/output_digests.py --json before.json
    ... change the code ...
    python scripts/output_digests.py --json after.json --compare before.json

Runs, each on deterministic synthetic frames (a camera panning over a texture):

* ``reference``: the model's own ``step`` loop in float32 (``flowgru.model``, no streamer);
* ``stream``: :class:`~flowgru.engine.streamer.DepthStreamer` (what ``flowgru predict`` runs)
  in every precision this CPU runs (int8 only where it is not refused);

for the two bundled models at 416×128 and the full-width model (width 1, seeded
initialisation) at 960×320. One digest per run covers every frame's depth bytes. Outputs
depend on the thread count in float32 (oneDNN), so the count is fixed (``--threads``, default
2) and recorded; compare digests from the same CPU and thread count only.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np
import torch

from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.streamer import DepthStreamer
from flowgru.fast import capability
from flowgru.model import FlowGRU
from flowgru.weights import load_model


def _models() -> list[tuple[str, FlowGRU, tuple[int, int], int]]:
    torch.manual_seed(0)
    full = FlowGRU(width=1.0).eval()
    return [
        ("bundled_flowgru", load_model("flowgru"), (416, 128), 6),
        ("bundled_per_frame", load_model("per_frame"), (416, 128), 6),
        ("full_width1", full, (960, 320), 3),
    ]


def _reference(model: FlowGRU, frames: list[np.ndarray]) -> str:
    digest = hashlib.sha256()
    prev, state = None, None
    with torch.inference_mode():
        for i, rgb in enumerate(frames):
            frame = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
            flow = None if i == 0 else torch.zeros(1, 2, *frame.shape[-2:])
            depth, state, _ = model.step(frame, prev, flow, state)
            digest.update(depth.numpy().tobytes())
            prev = frame
    return digest.hexdigest()


def _stream(model: FlowGRU, frames: list[np.ndarray], precision: str) -> str:
    streamer = DepthStreamer(model, flow="dis", precision=precision)
    digest = hashlib.sha256()
    for rgb in frames:
        digest.update(streamer.step(rgb).tobytes())
    return digest.hexdigest()


def digests() -> dict[str, str]:
    precisions = ["fp32", "bf16"]
    if capability.precision_refusal("int8", torch.device("cpu")) is None:
        precisions.append("int8")
    out: dict[str, str] = {}
    for name, model, (width, height), count in _models():
        frames = list(synthetic_frames(count, width, height, seed=7))
        out[f"{name}/reference"] = _reference(model, frames)
        for precision in precisions:
            out[f"{name}/stream_{precision}"] = _stream(model, frames, precision)
            print(f"{name} {precision} done", file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the digests here")
    parser.add_argument("--compare", help="a JSON of an earlier run to compare with")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    result = {
        "host": capability.describe(),
        "threads": args.threads,
        "torch": torch.__version__,
        "digests": digests(),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    if args.compare:
        with open(args.compare) as f:
            before = json.load(f)["digests"]
        changed = [k for k, v in result["digests"].items() if before.get(k) != v]
        missing = sorted(set(before) - set(result["digests"]))
        for key in changed:
            print(f"CHANGED {key}: {before.get(key)} -> {result['digests'][key]}")
        for key in missing:
            print(f"MISSING {key}")
        if changed or missing:
            return 1
        print(f"all {len(before)} digests identical")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
