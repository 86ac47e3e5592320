"""Training losses of the paper (Sec. III-B, eqs. 7-13), with the release's details.

    L = L^D + λ Σ_i L_i^O                        (7)
    L^SI = 1/N Σ s² − α/N² (Σ s)²,  s = log D − log G   (8), over valid GT pixels only
    L^DS = 1/N Σ |∇²D| e^{−γ|∇²I|}                (9), second-order differences (see below)
    L^D = L^SI + λ_D L^DS                         (10)
    L_i^PH = β (1 − SSIM)/2 + (1 − β) |I_i − W(I_i^{t−1}; R_i)|   (11)
    L_i^OS = 1/N_i Σ |∇²R_i| e^{−γ|∇²I_i|}        (12)
    L_i^O = L_i^PH + λ_O L_i^OS                   (13)

λ_D = 0.1, λ_O = 0.1, λ = 0.05, α = 0.5, β = 0.85, γ = 10. Images are RGB in [0, 1].

∇² in eqs. 9 and 12 comes in two forms (``smoothness``):

- ``"release"`` (the ``official`` preset): with forward differences gx(a) = a[:, x] − a[:, x+1],
  gy likewise, and s(d, i) = ½ mean|gx(d)| e^{−γ mean_c|gx(i)|} + ½ mean|gy(d)| e^{−γ
  mean_c|gy(i)|}, L = ½ [s(gx(P), gx(I)) + s(gy(P), gy(I))]: ∂xx, ∂yy and the mixed derivative
  twice (gy∘gx and gx∘gy), each with weight ¼, each mean over its own pixels.
- ``"second_order"`` (the ``paper`` preset, and the bundled models' training): mean |∂xx P|
  e^{−γ mean_c|∂xx I|} + mean |∂yy P| e^{−γ mean_c|∂yy I|}, no mixed term (about twice the
  release's value on the same maps).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from flowgru.ops.image import second_order_x, second_order_y, ssim
from flowgru.ops.warp import backward_warp

MIN_DEPTH = 1e-3  # exact zeros (after ReLU) become this before the log


@dataclass(frozen=True)
class LossWeights:
    depth_smoothness: float = 0.1  # λ_D
    flow_smoothness: float = 0.1  # λ_O
    flow: float = 0.05  # λ
    alpha: float = 0.5  # α, eq. 8
    beta: float = 0.85  # β, eq. 11
    gamma: float = 10.0  # γ, eqs. 9 and 12


def scale_invariant_loss(
    depth: torch.Tensor, target: torch.Tensor, alpha: float = 0.5
) -> torch.Tensor:
    """Eq. 8 per sample over pixels with target > 0, averaged over samples with any.

    ``depth`` is the raw network output. The release passes it through ReLU and turns exact
    zeros into 1e-3; here it is clamped to at least 1e-3, which is the same wherever the
    output is ≤ 0 or ≥ 1e-3 but continuous in between (a tiny positive output would
    otherwise get a log-gradient of up to 1e7). Samples without valid pixels contribute
    nothing (0 if the whole batch has none).
    """
    pred = depth.clamp_min(MIN_DEPTH)
    valid = (target > 0).to(pred.dtype)
    s = (torch.log(pred) - torch.log(target.clamp_min(MIN_DEPTH))) * valid
    dims = tuple(range(1, depth.dim()))
    count = valid.sum(dim=dims)
    n = count.clamp_min(1)
    per_sample = (s**2).sum(dim=dims) / n - alpha * s.sum(dim=dims) ** 2 / n**2  # eq. 8
    # the mean over samples with valid pixels as a masked mean: no boolean indexing, no
    # host sync (a sample without any is 0 and weighs 0; a batch without any gives 0)
    has = (count > 0).to(per_sample.dtype)
    return (per_sample * has).sum() / has.sum().clamp_min(1)


SMOOTHNESS_FORMS = ("release", "second_order")


def _gx(a: torch.Tensor) -> torch.Tensor:
    return a[..., :, :-1] - a[..., :, 1:]


def _gy(a: torch.Tensor) -> torch.Tensor:
    return a[..., :-1, :] - a[..., 1:, :]


def _first_order_smoothness(d: torch.Tensor, i: torch.Tensor, gamma: float) -> torch.Tensor:
    """s(d, i) of the release: ½ mean |gx d| e^{−γ mean_c|gx i|} + the same in y."""
    wx = torch.exp(-gamma * _gx(i).abs().mean(dim=1, keepdim=True))
    wy = torch.exp(-gamma * _gy(i).abs().mean(dim=1, keepdim=True))
    return 0.5 * (_gx(d).abs() * wx).mean() + 0.5 * (_gy(d).abs() * wy).mean()


def release_smoothness(
    field: torch.Tensor, image: torch.Tensor, gamma: float = 10.0
) -> torch.Tensor:
    """Eqs. 9 / 12 as the release computes them: ½ [s(gx P, gx I) + s(gy P, gy I)]."""
    return 0.5 * (
        _first_order_smoothness(_gx(field), _gx(image), gamma)
        + _first_order_smoothness(_gy(field), _gy(image), gamma)
    )


def smoothness(
    field: torch.Tensor, image: torch.Tensor, gamma: float = 10.0, form: str = "release"
) -> torch.Tensor:
    """Eqs. 9 / 12 in the given ``form`` (``"release"`` or ``"second_order"``)."""
    if form == "release":
        return release_smoothness(field, image, gamma)
    if form == "second_order":
        return edge_aware_smoothness(field, image, gamma)
    raise ValueError(f"smoothness form must be one of {SMOOTHNESS_FORMS}, got {form!r}")


def edge_aware_smoothness(
    field: torch.Tensor, image: torch.Tensor, gamma: float = 10.0
) -> torch.Tensor:
    """Eqs. 9 / 12, ``second_order`` form: |∂xx field| weighted by exp(−γ · mean_c |∂xx image|)
    plus the same in y, each averaged over its pixels."""
    weight_x = torch.exp(-gamma * second_order_x(image).abs().mean(dim=1, keepdim=True))
    weight_y = torch.exp(-gamma * second_order_y(image).abs().mean(dim=1, keepdim=True))
    return (second_order_x(field).abs() * weight_x).mean() + (
        second_order_y(field).abs() * weight_y
    ).mean()


def photometric_loss(image: torch.Tensor, warped: torch.Tensor, beta: float = 0.85) -> torch.Tensor:
    """Eq. 11: β · clip((1 − SSIM)/2, 0, 1) + (1 − β) · |I − Ī|, each averaged over pixels."""
    dssim = ((1 - ssim(image, warped)) / 2).clamp(0, 1)
    return beta * dssim.mean() + (1 - beta) * (image - warped).abs().mean()  # eq. 11


def flowgru_loss(
    depth: torch.Tensor,
    target: torch.Tensor,
    extras: dict,
    weights: LossWeights = LossWeights(),
    smoothness_form: str = "release",
) -> dict[str, torch.Tensor]:
    """The total loss of one frame (eq. 7) and its terms.

    ``depth`` is the model's output, ``target`` the GT depth N×1×H×W (0 = invalid) and
    ``extras`` the dict returned by ``FlowGRU.step`` (refined flows and RGB pyramids);
    ``smoothness_form`` is the model config's ``smoothness``.
    Returns ``si``, ``depth_smooth``, ``photo_1..3``, ``flow_smooth_1..3`` and ``total``.
    """
    frame = extras["images"][0]
    terms = {
        "si": scale_invariant_loss(depth, target, weights.alpha),
        "depth_smooth": smoothness(depth, frame, weights.gamma, smoothness_form),  # eq. 9
    }
    flow_total = depth.new_zeros(())
    for i, (flow, image, prev) in enumerate(
        zip(extras["flows"], extras["images"], extras["prev_images"]), start=1
    ):
        photo = photometric_loss(image, backward_warp(prev, flow), weights.beta)
        smooth = smoothness(flow, image, weights.gamma, smoothness_form)  # eq. 12
        terms[f"photo_{i}"] = photo
        terms[f"flow_smooth_{i}"] = smooth
        flow_total = flow_total + photo + weights.flow_smoothness * smooth  # eq. 13
    depth_loss = terms["si"] + weights.depth_smoothness * terms["depth_smooth"]  # eq. 10
    terms["total"] = depth_loss + weights.flow * flow_total  # eq. 7
    return terms
