"""Named benchmarks: ``flowgru evaluate --benchmark NAME --data ROOT --pred PRED``.

Each fixes the data layout, the clip (frames, stride, first scored frame), the depth cap, the
crop, the alignment and the consistency protocols as the video-depth papers evaluate; the
source of every choice is in ``source`` and in docs/benchmarks.md.

| name | layout | clip | cap | crop | alignment | TAE / OPW |
| --- | --- | --- | --- | --- | --- | --- |
| ``scannet-tae`` | scannet, first 20 scenes (sorted) | first 192 frames, scored 10..179 | 10 m | scannet | vda-clip | vda / off |
| ``scannet`` | scannet, first 100 scenes (sorted) | every 3rd of the first 270: 90 | 10 m | scannet | vda-clip | flowgru / nvds |
| ``sintel`` | sintel, final pass | first 100 | 70 m | none | vda-clip | flowgru / nvds |
| ``bonn`` | bonn | first 110 | 10 m | none | vda-clip | flowgru / nvds |
| ``kitti-eigen`` | kitti, the Eigen test drives | first 110 | 80 m | kitti-vda | vda-clip | flowgru / nvds |
| ``nyu`` | nyu (sync sequences) | first 500 | 10 m | nyu | vda-clip | - / nvds |
"""  # noqa: E501

from __future__ import annotations

from dataclasses import dataclass, field

from flowgru.errors import ConfigError


@dataclass(frozen=True)
class Benchmark:
    name: str
    layout: str
    reader: dict = field(default_factory=dict)  # options of the layout's reader
    settings: dict = field(default_factory=dict)  # EvalSettings fixed by the benchmark
    source: str = ""


_VIDEO = {
    "align": "vda-clip",
    "accuracy_mean": "clips",
    "min_depth": 1e-3,
    "pairs_in_selection": True,
}

BENCHMARKS = {
    b.name: b
    for b in (
        Benchmark(
            "scannet-tae",
            "scannet",
            {"scenes": 20, "max_frames": 192},
            {
                **_VIDEO,
                "cap": 10.0,
                "crop": "scannet",
                "tae": "on",
                "tae_protocol": "vda",
                "tdt": False,
                "opw": False,
                "clip_start": 10,
                "clip_frames": 170,
            },
            "Video Depth Anything's TAE evaluation (eval_tae.sh): 192-frame clips, frames "
            "10..179 (170 frames, 169 pairs), max depth 10 m, crop 8/8/11/11, first 20 scenes "
            "(VDA takes them in filesystem order; sorted here)",
        ),
        Benchmark(
            "scannet",
            "scannet",
            {"scenes": 100, "max_frames": 90, "stride": 3},
            {**_VIDEO, "cap": 10.0, "crop": "scannet", "opw_protocol": "nvds"},
            "Video Depth Anything's accuracy evaluation: 90 frames, every 3rd of the first "
            "270, crop 8/8/11/11, max depth 10 m, one scale and shift per video; first 100 "
            "scenes (sorted) as its extractor",
        ),
        Benchmark(
            "sintel",
            "sintel",
            {"pass_name": "final", "max_frames": 100},
            {**_VIDEO, "cap": 70.0, "crop": "none", "opw_protocol": "nvds"},
            "Video Depth Anything's accuracy evaluation: <= 100 frames, 70 m; the pass is "
            "not recorded there: final here (--sintel-pass clean to change)",
        ),
        Benchmark(
            "bonn",
            "bonn",
            {"max_frames": 110},
            {**_VIDEO, "cap": 10.0, "crop": "none", "opw_protocol": "nvds"},
            "Video Depth Anything's accuracy evaluation: 110 frames, 10 m (the first 110 of "
            "each sequence here; the start frame is not recorded in our sources)",
        ),
        Benchmark(
            "kitti-eigen",
            "kitti",
            {},
            {
                **_VIDEO,
                "cap": 80.0,
                "crop": "kitti-vda",
                "opw_protocol": "nvds",
                "split": "eigen-test-drives",
                "clip_frames": 110,
            },
            "Video Depth Anything's KITTI setting (110 frames, rows 0:374, columns 0:1242, "
            "80 m) on the drives of the Eigen test split (VDA's own KITTI scene list is not "
            "recorded in our sources)",
        ),
        Benchmark(
            "nyu",
            "nyu",
            {"max_frames": 500},
            {**_VIDEO, "cap": 10.0, "crop": "nyu", "opw_protocol": "nvds"},
            "Video Depth Anything's NYUv2-500 setting (500 frames, rows 45:471, columns 41:601, "
            "10 m) on NYU-v2's sync sequences (VDA's own NYU extraction is not recorded in "
            "our sources); no poses, so no TAE",
        ),
    )
}

# settings a benchmark fixes: the user may not set them as well
FIXED = ("cap", "min_depth", "crop", "align", "split")


def get_benchmark(name: str) -> Benchmark:
    if name not in BENCHMARKS:
        raise ConfigError(f"benchmark must be one of {', '.join(BENCHMARKS)}, got {name!r}")
    return BENCHMARKS[name]


def benchmark_settings(name: str, **user) -> dict:
    """``evaluate`` keyword arguments of benchmark ``name`` merged with the user's (a
    ``FIXED`` setting given by the user as well is a ConfigError naming it)."""
    b = get_benchmark(name)
    clash = [k for k in FIXED if user.get(k) is not None and k in b.settings]
    if clash:
        flags = ", ".join("--" + k.replace("_", "-") for k in clash)
        raise ConfigError(f"--benchmark {name} fixes {flags}; drop it")
    reader = dict(b.reader)
    if b.layout == "sintel" and user.get("sintel_pass"):
        reader["pass_name"] = user["sintel_pass"]
    out = {k: v for k, v in user.items() if v is not None and k != "sintel_pass"}
    out.update(b.settings)
    for key in ("tdt", "opw"):  # the user may switch a metric off, not on
        if user.get(key) is False:
            out[key] = False
    for key in ("tae_protocol", "opw_protocol"):  # a published protocol asked for wins
        if user.get(key) is not None:
            out[key] = user[key]
    out["layout"] = b.layout
    out["layout_options"] = reader
    out["benchmark"] = name
    return out
