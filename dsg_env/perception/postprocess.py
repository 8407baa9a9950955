"""The pre- and post-processing of the foundation detector (:mod:`dsg_env.perception.foundation`),
pure torch / numpy and testable without models: prompt packing (step 1 of that module's list),
GroundingDINO decoding (2), class-aware NMS (3), mask / box consistency (5) and the masked CLIP
crop (6). ``torch`` is imported inside the functions that need it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dsg_env.perception.detection import box_iou, mask_to_box
from dsg_env.perception.text import humanize_label

if TYPE_CHECKING:
    import torch

__all__ = ["CLIP_MEAN_RGB", "PromptChunk", "batched_nms", "build_prompts", "crop_with_mask", "grounded_postprocess",
           "nms", "refine_mask"]

CLIP_MEAN_RGB = (122, 116, 104)  # OpenAI CLIP normalisation mean x 255


# ---------------------------------------------------------------------------------------------
# Prompt packing
# ---------------------------------------------------------------------------------------------
@dataclass
class PromptChunk:
    """One GroundingDINO prompt: its text, the classes in it and each token's class.

    Attributes:
        text: ``"coffee table. mug. sofa."``.
        class_indices: indices into the configured class list, in prompt order.
        token_class: ``[T]`` int64, the configured class index each token belongs to, -1 for
            special tokens and separators.
    """

    text: str
    class_indices: list[int]
    token_class: np.ndarray


def build_prompts(classes, tokenizer, max_text_len: int) -> list[PromptChunk]:
    """Pack humanized class names into prompts that tokenize to at most ``max_text_len`` tokens.

    Classes whose humanized text repeats an earlier one are left out (the earlier class wins).

    Raises:
        ValueError: if one class alone does not fit.
    """
    seen: dict[str, int] = {}
    items = []
    for i, c in enumerate(classes):
        words = humanize_label(c)
        if not words:
            raise ValueError(f"class {c!r} is empty after humanizing")
        if words not in seen:
            seen[words] = i
            items.append((i, words))

    def encode(group):
        text = "".join(f"{w}. " for _, w in group).strip()
        enc = tokenizer(text, return_offsets_mapping=True, add_special_tokens=True)
        return text, enc["input_ids"], enc["offset_mapping"]

    chunks: list[list[tuple[int, str]]] = []
    cur: list[tuple[int, str]] = []
    for it in items:
        trial = [*cur, it]
        if len(encode(trial)[1]) <= max_text_len:
            cur = trial
            continue
        if not cur:
            raise ValueError(f"class {it[1]!r} alone exceeds the text encoder's max_text_len={max_text_len}")
        chunks.append(cur)
        cur = [it]
        if len(encode(cur)[1]) > max_text_len:
            raise ValueError(f"class {it[1]!r} alone exceeds the text encoder's max_text_len={max_text_len}")
    if cur:
        chunks.append(cur)

    out = []
    for group in chunks:
        text, ids, offsets = encode(group)
        spans, pos = [], 0
        for ci, w in group:
            start = text.index(w, pos)
            spans.append((ci, start, start + len(w)))
            pos = start + len(w)
        token_class = np.full(len(ids), -1, dtype=np.int64)
        for t, (s, e) in enumerate(offsets):
            if e <= s:
                continue  # special token
            for ci, a, b in spans:
                if s >= a and e <= b:
                    token_class[t] = ci
                    break
        out.append(PromptChunk(text=text, class_indices=[ci for ci, _ in group], token_class=token_class))
    return out


# ---------------------------------------------------------------------------------------------
# Post-processing (pure torch / numpy, testable without models)
# ---------------------------------------------------------------------------------------------
def grounded_postprocess(
    logits: torch.Tensor,
    pred_boxes: torch.Tensor,
    token_class: np.ndarray,
    image_size: tuple[int, int],
    box_threshold: float,
    text_threshold: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """GroundingDINO outputs of one image -> pixel boxes, scores and class indices.

    Args:
        logits: ``[Q, L]`` token logits (L = the model's ``max_text_len``; positions past the
            prompt are ignored for labels).
        pred_boxes: ``[Q, 4]`` normalised ``(cx, cy, w, h)``.
        token_class: ``[T]`` class index of each prompt token (-1 = none), ``T <= L``.
        image_size: ``(H, W)`` of the original image.
        box_threshold: keep queries whose max token probability is ``> box_threshold``.
        text_threshold: a class is a candidate label when one of its tokens is ``> text_threshold``.

    Returns:
        ``(boxes [N, 4] float32 pixel xyxy clipped to the image, scores [N] float32,
        classes [N] int64)``; queries without a candidate class or with a degenerate box are dropped.
    """
    import torch

    H, W = image_size
    probs = logits.float().sigmoid()
    scores = probs.max(dim=-1).values  # as transformers' post-processing: max over all tokens
    cx, cy, w, h = pred_boxes.float().unbind(-1)
    boxes = torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], dim=-1)
    boxes = boxes * torch.tensor([W, H, W, H], dtype=boxes.dtype, device=boxes.device)
    keep = scores > box_threshold

    tc = torch.as_tensor(np.asarray(token_class), device=logits.device)
    T = tc.shape[0]
    n_cls = int(tc.max().item()) + 1 if T and int(tc.max().item()) >= 0 else 0
    if n_cls == 0:
        empty = torch.zeros((0, 4), dtype=torch.float32)
        return empty, torch.zeros(0), torch.zeros(0, dtype=torch.int64)
    tok = probs[:, :T]
    tok = torch.where((tc >= 0)[None, :] & (tok > text_threshold), tok, torch.zeros_like(tok))
    # best token probability per class: scatter-max over the class index of each token
    per_class = torch.zeros((tok.shape[0], n_cls), dtype=tok.dtype, device=tok.device)
    idx = tc.clamp(min=0)[None, :].expand_as(tok)
    per_class = per_class.scatter_reduce(1, idx, tok, reduce="amax", include_self=True)
    best, cls = per_class.max(dim=-1)
    keep &= best > 0

    boxes[:, 0::2] = boxes[:, 0::2].clamp(0, W)
    boxes[:, 1::2] = boxes[:, 1::2].clamp(0, H)
    keep &= (boxes[:, 2] - boxes[:, 0] > 0) & (boxes[:, 3] - boxes[:, 1] > 0)
    return boxes[keep].float().cpu(), scores[keep].float().cpu(), cls[keep].cpu()


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression (torchvision's ``nms`` semantics, in plain torch).

    Args:
        boxes: ``[N, 4]`` xyxy.
        scores: ``[N]``.
        iou_threshold: a box is suppressed when its IoU with a kept higher-scored box is ``>`` this.

    Returns:
        ``[K]`` int64 indices of kept boxes, by decreasing score.
    """
    import torch

    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.int64)
    b = boxes.float()
    area = (b[:, 2] - b[:, 0]).clamp(min=0) * (b[:, 3] - b[:, 1]).clamp(min=0)
    lt = torch.maximum(b[:, None, :2], b[None, :, :2])
    rb = torch.minimum(b[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = area[:, None] + area[None, :] - inter
    iou = torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))
    order = torch.argsort(scores, descending=True, stable=True)
    suppressed = torch.zeros(len(b), dtype=torch.bool)
    keep = []
    for i in order.tolist():
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_threshold
    return torch.tensor(keep, dtype=torch.int64)


def batched_nms(boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou_threshold: float):
    """Class-aware NMS: boxes of different classes never suppress each other (coordinate offset trick).

    Returns:
        ``[K]`` int64 kept indices, by decreasing score.
    """
    if boxes.numel() == 0:
        return nms(boxes, scores, iou_threshold)
    offset = (boxes.max() + 1.0) * classes.to(boxes.dtype)
    return nms(boxes + offset[:, None], scores, iou_threshold)


def refine_mask(
    mask: np.ndarray,
    det_box,
    min_area: int,
    margin: float,
    min_box_iou: float,
    keep_largest_component: bool = False,
) -> np.ndarray | None:
    """Make a SAM mask consistent with its prompt box; ``None`` when it should be dropped.

    Args:
        mask: ``[H, W]`` bool mask.
        det_box: ``(x0, y0, x1, y1)`` detector box in pixels.
        min_area: fewer pixels than this after clipping -> ``None``.
        margin: pixels outside ``det_box`` grown by ``margin * (w, h)`` on each side are removed.
        min_box_iou: IoU of the mask's tight box with ``det_box`` below this -> ``None``.
        keep_largest_component: keep only the largest 8-connected component.

    Returns:
        The refined ``[H, W]`` bool mask, or ``None``.
    """
    mask = np.asarray(mask, dtype=bool).copy()
    H, W = mask.shape
    x0, y0, x1, y1 = (float(v) for v in det_box)
    mx, my = margin * (x1 - x0), margin * (y1 - y0)
    c0, r0 = int(np.floor(max(0.0, x0 - mx))), int(np.floor(max(0.0, y0 - my)))
    c1, r1 = int(np.ceil(min(float(W), x1 + mx))), int(np.ceil(min(float(H), y1 + my)))
    keep = np.zeros_like(mask)
    keep[r0:r1, c0:c1] = True
    mask &= keep
    if keep_largest_component and mask.any():
        import cv2

        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        if n > 2:
            mask = lab == (1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))
    if np.count_nonzero(mask) < min_area:
        return None
    if box_iou(np.asarray([mask_to_box(mask)]), np.asarray([[x0, y0, x1, y1]]))[0, 0] < min_box_iou:
        return None
    return mask


def crop_with_mask(
    rgb: np.ndarray, mask: np.ndarray, box, padding: float, padding_px: int, background=CLIP_MEAN_RGB
) -> np.ndarray:
    """The padded crop around ``box`` with pixels outside ``mask`` set to ``background``.

    Args:
        rgb: ``[H, W, 3]`` uint8.
        mask: ``[H, W]`` bool.
        box: ``(x0, y0, x1, y1)`` pixels.
        padding: fraction of the box's width / height added on each side.
        padding_px: pixels added on each side on top.
        background: RGB fill.

    Returns:
        ``[h, w, 3]`` uint8 crop (at least 1x1), clipped to the image.
    """
    H, W = mask.shape
    x0, y0, x1, y1 = (float(v) for v in box)
    px, py = padding * (x1 - x0) + padding_px, padding * (y1 - y0) + padding_px
    c0, r0 = max(0, int(np.floor(x0 - px))), max(0, int(np.floor(y0 - py)))
    c1, r1 = min(W, int(np.ceil(x1 + px))), min(H, int(np.ceil(y1 + py)))
    c1, r1 = max(c1, c0 + 1), max(r1, r0 + 1)
    crop = rgb[r0:r1, c0:c1].copy()
    crop[~mask[r0:r1, c0:c1]] = np.asarray(background, dtype=np.uint8)
    return crop

