"""Multi-granularity visual descriptions of objects (paper, Section "Spatial Relationship Reasoning").

For each object the paper takes "the observation in which the object occupies the largest image
region" (:func:`dsg_env.relations.objects.select_best_views`), then produces an **object-level**
description (the instance mask: appearance, colour, material) and a **context-level** description
("the object mask is expanded by a fixed factor of 2.5, and the enlarged image region" shows the
neighbours), and turns both into a structured representation ``{category, visual_context}`` with
few-shot prompts. Two describers produce the same :class:`ObjectDescription`:

- :class:`VLMDescriber`: a vision-language model behind an OpenAI-compatible chat API (the paper uses
  the Describe Anything Model; any VLM server works), images as base64 data URLs.
- :class:`RuleDescriber`: offline, no weights: dominant colour names (nearest entry of a CIE-Lab
  colour table), a size class from the 3D box, and which other objects are visible in the context
  crop and where (left / right / above / below of the object, in the image).

``ObjectDescription.describer`` says which one produced a description.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from dsg_env.relations.llm_client import ChatClient, LLMError, image_part, text_part
from dsg_env.relations.objects import RelationObject, View
from dsg_env.relations.relation import AnswerError, Failure, parse_json_answer

__all__ = [
    "COLOUR_TABLE",
    "DescribeConfig",
    "Neighbour",
    "ObjectDescription",
    "RuleDescriber",
    "VLMDescriber",
    "colour_names",
    "context_box",
    "mask_box",
    "size_class",
]

# Named colours as sRGB prototypes; a pixel takes the name of the nearest prototype in CIE Lab.
COLOUR_TABLE: dict[str, tuple[int, int, int]] = {
    "black": (20, 20, 20),
    "grey": (128, 128, 128),
    "white": (245, 245, 245),
    "red": (200, 30, 35),
    "orange": (240, 130, 30),
    "yellow": (240, 215, 50),
    "green": (50, 160, 60),
    "cyan": (40, 190, 200),
    "blue": (40, 80, 200),
    "purple": (120, 50, 160),
    "pink": (240, 140, 190),
    "brown": (120, 75, 40),
    "beige": (220, 200, 160),
}


@dataclass(frozen=True)
class DescribeConfig:
    """Settings of both describers.

    Attributes:
        context_scale: the context region is the object's mask box scaled by this about its centre
            (paper: 2.5), clipped to the image.
        max_colours: at most this many colour names per object.
        min_colour_fraction: a colour is named when at least this fraction of the pixels has it.
        max_colour_pixels: colours are estimated on at most this many pixels (an even stride).
        small_max: objects whose largest box side is below this (m) are "small".
        medium_max: ... below this "medium", otherwise "large".
        min_neighbour_fraction: a neighbour must cover this fraction of the context crop...
        min_neighbour_pixels: ... and at least this many pixels.
        max_neighbours: the largest neighbours kept.
    """

    context_scale: float = 2.5
    max_colours: int = 2
    min_colour_fraction: float = 0.2
    max_colour_pixels: int = 4096
    small_max: float = 0.3
    medium_max: float = 1.0
    min_neighbour_fraction: float = 0.02
    min_neighbour_pixels: int = 10
    max_neighbours: int = 6

    def __post_init__(self):
        if self.context_scale < 1.0:
            raise ValueError(f"context_scale must be >= 1, got {self.context_scale}")
        if not 0 < self.small_max < self.medium_max:
            raise ValueError("size classes need 0 < small_max < medium_max")


@dataclass(frozen=True)
class Neighbour:
    """Another object seen in the context crop.

    Attributes:
        object_id, label: who it is.
        direction: where it is relative to the object in the image: ``left``, ``right``, ``above``,
            ``below`` (of the object's mask centroid, the dominant image axis).
        fraction: fraction of the context crop it covers.
    """

    object_id: str
    label: str
    direction: str
    fraction: float


@dataclass
class ObjectDescription:
    """The visual description of one object.

    Attributes:
        object_id, label: the object.
        object_text: object-level description (appearance).
        context_text: context-level description (surroundings).
        category: structured representation, the object category.
        visual_context: structured representation, its visual context.
        describer: which describer produced it (``"rule"`` or ``"vlm:<model>"``).
        colours: dominant colour names (rule describer; empty for the VLM).
        size_class: ``small`` / ``medium`` / ``large`` from the 3D box.
        neighbours: objects seen in the context crop (rule describer).
        frame_index: the frame of the view used, ``-1`` without a view.
    """

    object_id: str
    label: str
    object_text: str
    context_text: str
    category: str
    visual_context: str
    describer: str
    colours: list[str] = field(default_factory=list)
    size_class: str = ""
    neighbours: list[Neighbour] = field(default_factory=list)
    frame_index: int = -1

    def structured(self) -> dict:
        """The structured representation the reasoner gets: ``{category, visual_context}``."""
        return {"category": self.category, "visual_context": self.visual_context}

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------------------------
# Crops
# ---------------------------------------------------------------------------------------------
def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight box ``(r0, r1, c0, c1)`` (half-open) of a non-empty ``[H, W]`` bool mask."""
    m = np.asarray(mask, dtype=bool)
    rows, cols = np.any(m, axis=1), np.any(m, axis=0)
    if not rows.any():
        raise ValueError("mask is empty")
    r = np.nonzero(rows)[0]
    c = np.nonzero(cols)[0]
    return int(r[0]), int(r[-1]) + 1, int(c[0]), int(c[-1]) + 1


def context_box(box: tuple[int, int, int, int], scale: float, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """The box scaled by ``scale`` about its centre, clipped to an image of ``shape = (H, W)``."""
    r0, r1, c0, c1 = box
    H, W = shape
    cr, cc = (r0 + r1) / 2, (c0 + c1) / 2
    hh, hw = (r1 - r0) * scale / 2, (c1 - c0) * scale / 2
    return (max(0, int(np.floor(cr - hh))), min(H, int(np.ceil(cr + hh))),
            max(0, int(np.floor(cc - hw))), min(W, int(np.ceil(cc + hw))))


def size_class(size: np.ndarray, config: DescribeConfig) -> str:
    """``small`` / ``medium`` / ``large`` from the largest side of a ``[3]`` box size (m)."""
    m = float(np.max(size))
    return "small" if m < config.small_max else "medium" if m < config.medium_max else "large"


_PROTO_LAB: np.ndarray | None = None


def _rgb2lab(rgb: np.ndarray) -> np.ndarray:
    from skimage.color import rgb2lab

    return rgb2lab(np.asarray(rgb, dtype=np.float64).reshape(-1, 1, 3) / 255.0).reshape(-1, 3)


def colour_names(pixels: np.ndarray, config: DescribeConfig | None = None) -> list[tuple[str, float]]:
    """Dominant colour names of ``[N, 3]`` uint8 pixels.

    Each pixel takes the name of the nearest :data:`COLOUR_TABLE` prototype in CIE Lab (Euclidean,
    CIE76); names covering at least ``min_colour_fraction`` are returned, largest first.

    Returns:
        ``[(name, fraction)]``, at most ``max_colours``.
    """
    global _PROTO_LAB
    cfg = config or DescribeConfig()
    px = np.asarray(pixels).reshape(-1, 3)
    if len(px) == 0:
        return []
    if len(px) > cfg.max_colour_pixels:
        px = px[:: int(np.ceil(len(px) / cfg.max_colour_pixels))]
    if _PROTO_LAB is None:
        _PROTO_LAB = _rgb2lab(np.array(list(COLOUR_TABLE.values())))
    lab = _rgb2lab(px)
    d = ((lab[:, None, :] - _PROTO_LAB[None]) ** 2).sum(-1)
    counts = np.bincount(d.argmin(1), minlength=len(COLOUR_TABLE)) / len(px)
    names = list(COLOUR_TABLE)
    order = np.argsort(-counts, kind="stable")
    return [(names[k], float(counts[k])) for k in order[: cfg.max_colours] if counts[k] >= cfg.min_colour_fraction]


def _join(words: list[str]) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " and " + words[-1]


def _size_text(size: np.ndarray) -> str:
    return " x ".join(f"{v:.2f}" for v in size) + " m"


_DIR_TEXT = {"left": "to the left of it", "right": "to the right of it", "above": "above it", "below": "below it"}


def _neighbours(view: View, ctx: tuple[int, int, int, int], object_id: str, config: DescribeConfig) -> list[Neighbour]:
    if view.labels_image is None:
        return []
    r0, r1, c0, c1 = ctx
    lab = view.labels_image[r0:r1, c0:c1]
    own = view.mask[r0:r1, c0:c1]
    ids, counts = np.unique(lab[~own], return_counts=True)
    rr, cc = np.nonzero(view.mask)
    cy, cx = rr.mean(), cc.mean()
    total = lab.size
    out = []
    for iid, cnt in zip(ids.tolist(), counts.tolist()):
        if iid == 0 or iid == view.instance_id or iid not in view.labels_by_id:
            continue
        oid, label = view.labels_by_id[iid]
        if oid == object_id or cnt < config.min_neighbour_pixels or cnt / total < config.min_neighbour_fraction:
            continue
        nr, nc = np.nonzero(lab == iid)
        dy, dx = nr.mean() + r0 - cy, nc.mean() + c0 - cx
        if abs(dx) >= abs(dy):
            direction = "right" if dx > 0 else "left"
        else:
            direction = "below" if dy > 0 else "above"  # image rows grow downward
        out.append(Neighbour(oid, label, direction, cnt / total))
    out.sort(key=lambda n: (-n.fraction, n.object_id))
    return out[: config.max_neighbours]


# ---------------------------------------------------------------------------------------------
# Rule-based describer (offline)
# ---------------------------------------------------------------------------------------------
class RuleDescriber:
    """Offline describer: colour names, size class and the labelled neighbours of the context crop.

    Its ``category`` is the object's label (it recognises nothing); its ``visual_context`` lists the
    neighbours and where they appear, so a reasoner gets real neighbourhood evidence.
    """

    name = "rule"
    deterministic = True  # a RelationMemo may keep its descriptions

    def __init__(self, config: DescribeConfig | None = None):
        self.config = config or DescribeConfig()
        self.failures: list[Failure] = []

    def describe(self, obj: RelationObject) -> ObjectDescription:
        """Describe one object (from its ``view`` when it has one, from its box otherwise)."""
        cfg = self.config
        sc = size_class(obj.box.size, cfg)
        if obj.view is None:
            text = f"a {sc} {obj.label}, about {_size_text(obj.box.size)}"
            ctx = "no image observation of its surroundings"
            return ObjectDescription(obj.object_id, obj.label, text, ctx, obj.label, ctx, self.name, [], sc, [], -1)
        view = obj.view
        box = mask_box(view.mask)
        ctx_box = context_box(box, cfg.context_scale, view.shape)
        cols = [n for n, _ in colour_names(view.rgb[view.mask], cfg)]
        colour = f"{_join(cols)} " if cols else ""
        text = f"a {sc} {colour}{obj.label}, about {_size_text(obj.box.size)}"
        neigh = _neighbours(view, ctx_box, obj.object_id, cfg)
        if neigh:
            parts = [f"a {n.label} {_DIR_TEXT[n.direction]}" for n in neigh]
            ctx = f"around the {obj.label}: " + "; ".join(parts)
        elif view.labels_image is not None:
            ctx = f"no other labelled object is visible around the {obj.label}"
        else:
            r0, r1, c0, c1 = ctx_box
            ring = ~view.mask[r0:r1, c0:c1]
            around = [n for n, _ in colour_names(view.rgb[r0:r1, c0:c1][ring], cfg)]
            ctx = f"the surroundings of the {obj.label} are mostly {_join(around) or 'mixed colours'}"
        vis = (f"{_join(cols)}; " if cols else "") + ctx
        return ObjectDescription(obj.object_id, obj.label, text, ctx, obj.label, vis, self.name, cols, sc, neigh,
                                 view.frame_index)

    def describe_all(self, objects: Iterable[RelationObject]) -> dict[str, ObjectDescription]:
        return {o.object_id: self.describe(o) for o in objects}


# ---------------------------------------------------------------------------------------------
# VLM describer (OpenAI-compatible chat API)
# ---------------------------------------------------------------------------------------------
OBJECT_PROMPT = (
    "The image shows one object of an indoor scene; pixels that are not part of the object are greyed out. "
    "Its detector label is '{label}'. Describe the object itself in one or two sentences: appearance, colour, "
    "material, shape. Do not describe the background."
)
CONTEXT_PROMPT = (
    "The image shows a '{label}' (outlined in red) and its surroundings. In one or two sentences, describe the "
    "objects around it and where they are relative to the {label} (on, under, next to, left, right, behind, "
    "inside...)."
)
STRUCTURE_SYSTEM = (
    "You turn descriptions of an object in an indoor scene into a structured representation. Answer with one "
    'JSON object only: {"category": <the object category, a short noun>, "visual_context": <one sentence on '
    "its surroundings and how it is placed relative to its neighbours>}."
)
# Few-shot examples of the structured representation (user: the two descriptions, assistant: JSON).
FEW_SHOT: tuple[tuple[str, str], ...] = (
    (
        "Label: Mug\nObject description: A white ceramic mug with a curved handle.\n"
        "Context description: The mug stands on a wooden dining table, next to a glass bowl on its left.",
        '{"category": "mug", "visual_context": "standing on a wooden dining table, a glass bowl to its left"}',
    ),
    (
        "Label: Apple\nObject description: A round red apple with a short stem.\n"
        "Context description: The apple lies inside a blue bowl together with a banana.",
        '{"category": "apple", "visual_context": "lying inside a blue bowl, beside a banana"}',
    ),
    (
        "Label: Box\nObject description: A brown cardboard box with a taped lid.\n"
        "Context description: The box is on the floor beneath a table, between two chair legs.",
        '{"category": "box", "visual_context": "on the floor under a table, between chair legs"}',
    ),
)


def _grey_outside(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = rgb.astype(np.float32)
    out[~mask] = 0.25 * out[~mask] + 0.75 * 128.0
    return out.round().astype(np.uint8)


def _outline(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    from scipy.ndimage import binary_dilation

    edge = binary_dilation(mask, iterations=2) & ~mask
    out = rgb.copy()
    out[edge] = (255, 0, 0)
    return out


class VLMDescriber:
    """Descriptions from a vision-language model through :class:`~dsg_env.relations.llm_client.ChatClient`.

    Three requests per object with a view (all cached by the client): the object crop (outside the
    mask greyed out), the context crop (mask box x ``context_scale``, the object outlined), and a
    text-only few-shot request turning both into ``{category, visual_context}``. A malformed
    structured answer is retried once, then the failure is recorded and the context description
    stands in. An object without a view gets a box-only description and no request.

    Args:
        client: the chat client.
        config: crop settings.
        image_format: ``"PNG"`` or ``"JPEG"`` for the data URLs.
    """

    def __init__(self, client: ChatClient, config: DescribeConfig | None = None, image_format: str = "PNG"):
        self.client = client
        self.config = config or DescribeConfig()
        self.image_format = image_format
        self.failures: list[Failure] = []

    @property
    def name(self) -> str:
        return f"vlm:{self.client.model}"

    def crops(self, view: View) -> tuple[np.ndarray, np.ndarray]:
        """``(object crop, context crop)`` as ``[h, w, 3]`` uint8 images."""
        box = mask_box(view.mask)
        r0, r1, c0, c1 = box
        obj = _grey_outside(view.rgb[r0:r1, c0:c1], view.mask[r0:r1, c0:c1])
        R0, R1, C0, C1 = context_box(box, self.config.context_scale, view.shape)
        ctx = _outline(view.rgb[R0:R1, C0:C1], view.mask[R0:R1, C0:C1])
        return obj, ctx

    def _ask(self, obj: RelationObject, prompt: str, image: np.ndarray) -> str:
        msgs = [{"role": "user", "content": [text_part(prompt), image_part(image, self.image_format)]}]
        return self.client.chat(msgs).text.strip()

    def _structure(self, obj: RelationObject, obj_text: str, ctx_text: str) -> tuple[str, str] | None:
        msgs: list[dict] = [{"role": "system", "content": STRUCTURE_SYSTEM}]
        for u, a in FEW_SHOT:
            msgs += [{"role": "user", "content": u}, {"role": "assistant", "content": a}]
        msgs.append({"role": "user", "content": f"Label: {obj.label}\nObject description: {obj_text}\n"
                                                f"Context description: {ctx_text}"})
        raw = ""
        for attempt in range(2):
            raw = self.client.chat(msgs).text
            try:
                d = parse_json_answer(raw, ("category", "visual_context"))
                if not all(isinstance(d[k], str) and d[k].strip() for k in ("category", "visual_context")):
                    raise AnswerError("category and visual_context must be non-empty strings")
                return d["category"].strip(), d["visual_context"].strip()
            except AnswerError as e:
                if attempt == 1:
                    self.failures.append(Failure("describe", (obj.object_id,), f"structured answer: {e}", raw))
                    return None
                msgs = msgs + [{"role": "assistant", "content": raw},
                               {"role": "user", "content": f"That answer is invalid ({e}). Reply with the JSON "
                                                           "object only."}]
        return None

    def describe(self, obj: RelationObject) -> ObjectDescription:
        """Describe one object; HTTP failures are recorded and give a box-only description."""
        sc = size_class(obj.box.size, self.config)
        fallback = f"a {sc} {obj.label}, about {_size_text(obj.box.size)}"
        if obj.view is None:
            ctx = "no image observation of its surroundings"
            return ObjectDescription(obj.object_id, obj.label, fallback, ctx, obj.label, ctx, self.name, [], sc, [], -1)
        o_img, c_img = self.crops(obj.view)
        try:
            o_text = self._ask(obj, OBJECT_PROMPT.format(label=obj.label), o_img)
            c_text = self._ask(obj, CONTEXT_PROMPT.format(label=obj.label), c_img)
            st = self._structure(obj, o_text, c_text)
        except LLMError as e:
            self.failures.append(Failure("describe", (obj.object_id,), f"http: {e}"))
            ctx = "no description (the VLM request failed)"
            return ObjectDescription(obj.object_id, obj.label, fallback, ctx, obj.label, ctx, self.name, [], sc, [],
                                     obj.view.frame_index)
        category, vis = st if st is not None else (obj.label, c_text)
        return ObjectDescription(obj.object_id, obj.label, o_text, c_text, category, vis, self.name, [], sc, [],
                                 obj.view.frame_index)

    def describe_all(self, objects: Iterable[RelationObject]) -> dict[str, ObjectDescription]:
        return {o.object_id: self.describe(o) for o in objects}
