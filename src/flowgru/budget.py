"""Peak memory estimated from the run's size, model width and batch before anything is
allocated: a run that cannot fit is refused in one line stating the estimate and what is
available, instead of allocating until the allocator fails.

The figures are bytes per pixel measured on the CPU (fp32, peak RSS of one step, and of a
forward and backward pass of a clip for training), fitted as ``a + b x width`` and rounded
down: the estimate is a lower bound, so a refusal is certain to be right, while a run just
under the line may still need more (threads, the video writer, the optimiser state).
"""

from __future__ import annotations

from pathlib import Path

from flowgru.arrays import available_memory as host_memory
from flowgru.arrays import gib
from flowgru.errors import ConfigError

# bytes per pixel of one inference step (frames, flow, activations, state), a + b x width
INFER_BYTES = (200.0, 350.0)
# bytes per pixel and frame of the graph training keeps for the backward pass
TRAIN_BYTES = (250.0, 2200.0)


# bytes per pixel of bench's flow timing: DIS (medium) on a pair of synthetic pan frames.
# Peak RSS (VmHWM) over a warmed process, measured on 512x512 to 2048x2048: DIS on a
# pair 66 B/px (the two frames 6, the flow 8, OpenCV's pyramids and buffers 52), the pan
# texture the frames are cut from 46 more (3 frame widths of float32 noise, resized and
# clipped): 112-122 in all (tests/reliability/test_budget.py measures it again)
FLOW_BYTES = 110.0


def flow_bytes(width: int, height: int) -> int:
    return int(width * height * FLOW_BYTES)


def predict_bytes(width: int, height: int, model_width: float) -> int:
    a, b = INFER_BYTES
    return int(width * height * (a + b * model_width))


def train_bytes(crop: tuple[int, int], batch: int, frames: int, model_width: float) -> int:
    """``batch`` clips of ``frames`` frames in the graph at once, ``crop`` = (h, w)."""
    a, b = TRAIN_BYTES
    return int(crop[0] * crop[1] * batch * frames * (a + b * model_width))


def available_memory() -> int | None:
    """Bytes this process can still allocate: the host's available memory, less where a
    limit of the process says so (``ulimit -v`` / ``-d``: the limit less what is mapped
    already; a cgroup v2 ``memory.max``: less what the group uses)."""
    found = [host_memory()]
    try:
        import resource

        status = Path("/proc/self/status").read_text(encoding="ascii")
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        for limit, field in ((resource.RLIMIT_AS, "VmSize"), (resource.RLIMIT_DATA, "VmData")):
            soft = resource.getrlimit(limit)[0]
            if soft != resource.RLIM_INFINITY and field in fields:
                found.append(max(0, soft - int(fields[field].split()[0]) * 1024))
    except (ImportError, OSError, ValueError, IndexError):
        pass
    found.append(_cgroup_headroom())
    known = [n for n in found if n is not None]
    return min(known) if known else None


def _cgroup_headroom() -> int | None:
    """``memory.max`` less ``memory.current`` of this process's cgroup (v2), or None."""
    try:
        line = Path("/proc/self/cgroup").read_text(encoding="ascii").splitlines()[0]
        group = Path("/sys/fs/cgroup" + line.split("::", 1)[1])
        limit = (group / "memory.max").read_text(encoding="ascii").strip()
        if limit == "max":
            return None
        used = int((group / "memory.current").read_text(encoding="ascii"))
        return max(0, int(limit) - used)
    except (OSError, ValueError, IndexError):
        return None


def check_fits(needed: int, what: str, hint: str, available: int | None = None) -> None:
    """ConfigError when ``needed`` bytes exceed the memory available now."""
    free = available_memory() if available is None else available
    if free is not None and needed > free:
        need, have = gib(needed), gib(free)
        if need == have:  # 7.4 GiB needed, 7.4 GiB available: show where they differ
            need, have = f"{needed / 2**30:.3f} GiB", f"{free / 2**30:.3f} GiB"
        raise ConfigError(f"{what} needs about {need} of memory, {have} are available; {hint}")


def device_memory(device) -> int | None:
    """Free bytes on ``device``: a CUDA GPU's free memory, else the host's available RAM."""
    if getattr(device, "type", str(device)) == "cuda":
        import torch

        try:
            return int(torch.cuda.mem_get_info(device)[0])
        except Exception:  # no driver, a device that went away: do not guess
            return None
    return available_memory()


def check_train_memory(cfg) -> None:
    """Refuse a training config whose clips cannot fit: ``data.crop`` x the per-process
    batch x the frames kept for back-propagation (``train.bptt``, at most a clip)."""
    import os

    import torch

    d, t = cfg.data, cfg.train
    world = max(1, int(os.environ.get("WORLD_SIZE", "1") or 1))
    batch = max(1, t.batch_size // world)
    frames = max(1, min(t.bptt, d.clip_length))
    device = t.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if str(device).startswith("cuda"):
        local = int(os.environ.get("LOCAL_RANK", "0") or 0)
        device = torch.device("cuda", local) if str(device) == "cuda" else torch.device(device)
    else:
        device = torch.device("cpu")
    need = train_bytes(tuple(d.crop), batch, frames, cfg.model.width)
    check_fits(
        need,
        f"data.crop {d.crop[0]}x{d.crop[1]} (height x width) with {batch} clip(s) of {frames} "
        f"frame(s) per process (model width {cfg.model.width:g})",
        "use a smaller data.crop, train.batch_size or train.bptt",
        available=device_memory(device),
    )
