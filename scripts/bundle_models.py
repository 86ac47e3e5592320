"""Copy trained models into the package as its bundled defaults (weights as safetensors with
their config and provenance).  Usage: python scripts/bundle_models.py [RUNS_DIR]"""

from __future__ import annotations

import sys
from pathlib import Path

from flowgru.weights import ASSETS, load_model, save_weights

BUNDLE = {"flowgru": "flowgru", "per_frame": "per_frame"}  # asset name -> run folder


def main() -> None:
    runs = Path(sys.argv[1] if len(sys.argv) > 1 else "runs")
    for asset, run in BUNDLE.items():
        source = runs / run / "model.safetensors"
        model = load_model(source)
        extra = {
            "size": [416, 128],
            "trained_on": "flowgru synth --drives 12 --frames 60 --seed 0 --size 416x128",
            "config": "src/flowgru/configs/synthetic_cpu_small.yaml",
            "flow": "dis",
        }
        save_weights(ASSETS / f"{asset}.safetensors", model, extra=extra)
        size = (ASSETS / f"{asset}.safetensors").stat().st_size
        print(f"{source} -> {ASSETS / f'{asset}.safetensors'} ({size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
