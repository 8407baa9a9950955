"""Foundation-model perception: GroundingDINO boxes -> SAM masks -> CLIP features of the masked crop.

The paper's detector (Section "Object Representation and Association"): for frame ``I_t`` the
open-vocabulary detector GroundingDINO predicts boxes ``b_{t,i}`` from a class prompt, SAM turns
each box into an instance mask ``m_{t,i}``, and CLIP encodes the masked object region into the
instance feature ``f_{t,i}``. Everything runs through ``transformers``; models load from a local
directory or a hub id named in :class:`FoundationConfig` (with ``local_files_only=True`` nothing is
downloaded). ``transformers`` is imported on first use only.

Pre/post-processing, per frame:

1. The class list is humanized (``"CoffeeTable" -> "coffee table"``) and packed into prompts of
   ``"a. b. c."`` that fit the text encoder's ``max_text_len``; each token is mapped to the class
   whose characters it covers (tokenizer offsets).
2. GroundingDINO post-processing as in ``GroundingDinoProcessor.post_process_grounded_object_detection``
   (sigmoid, box score = max token probability, keep ``score > box_threshold``, cxcywh -> pixel
   xyxy), then each kept box is labelled with the class whose tokens reach the highest probability
   among tokens above ``text_threshold``; boxes with no such token are dropped. Boxes are clipped to
   the image and degenerate ones dropped.
3. Class-aware NMS (torch ops) at ``nms_iou``, then the ``max_detections`` best.
4. SAM with the boxes as prompts (one image embedding per frame), ``multimask_output=True``; the
   candidate with the highest predicted IoU is kept.
5. Mask / box consistency: mask pixels outside the detector box expanded by ``mask_box_margin`` are
   removed; the largest connected component is kept when ``keep_largest_component``; a mask with
   fewer than ``min_mask_area`` pixels, or whose tight box has IoU below ``min_mask_box_iou`` with
   the detector box, is dropped. The detection's box is then the mask's tight box.
6. CLIP image features of the crop around the mask's box, padded by ``crop_padding`` (fraction of
   the box size) plus ``crop_padding_px``, clipped to the image, with the pixels outside the mask
   set to ``background`` (the CLIP mean colour by default); L2-normalised.

Steps 1-3, 5 and 6 are the model-free functions of :mod:`dsg_env.perception.postprocess`
(used as ``postprocess.*``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dsg_env.perception import postprocess
from dsg_env.perception.detection import Detection, mask_to_box
from dsg_env.perception.text import quiet_model_loading

if TYPE_CHECKING:
    from dsg_env.geometry import Frame

__all__ = ["DEFAULT_CLASSES", "FoundationConfig", "FoundationDetector"]

#: AI2-THOR object types prompted by default (receptacles and small objects of the four
#: Dyn-THOR room categories; structure such as floor and walls is background).
DEFAULT_CLASSES: tuple[str, ...] = (
    "AlarmClock", "Apple", "ArmChair", "Bed", "Book", "Bottle", "Bowl", "Box", "Bread", "Cabinet",
    "Candle", "CellPhone", "Chair", "CoffeeMachine", "CoffeeTable", "CounterTop", "Cup", "Desk",
    "DiningTable", "Drawer", "Dresser", "Egg", "Faucet", "Fork", "Fridge", "GarbageCan", "HousePlant",
    "Kettle", "Knife", "Lamp", "Laptop", "Lettuce", "Microwave", "Mirror", "Mug", "Pan", "Painting",
    "Pen", "Pillow", "Plate", "Pot", "Potato", "RemoteControl", "Shelf", "SideTable", "Sink",
    "SoapBar", "SoapBottle", "Sofa", "Spoon", "Statue", "StoveBurner", "Television", "Toaster",
    "Toilet", "Tomato", "Towel", "Vase", "WineBottle",
)  # fmt: skip


@dataclass
class FoundationConfig:
    """GroundingDINO + SAM + CLIP detector configuration.

    Attributes:
        detector_model: GroundingDINO directory or hub id (``AutoModelForZeroShotObjectDetection``
            + ``AutoProcessor``).
        segmenter_model: SAM directory or hub id (``SamModel`` + ``SamProcessor``).
        clip_model: CLIP directory or hub id (a model with ``get_image_features`` +
            ``AutoImageProcessor``).
        classes: class names prompted (AI2-THOR types or free words); detections carry them.
        box_threshold: keep boxes whose best token probability exceeds this (GroundingDINO's
            demo default 0.35).
        text_threshold: tokens above this name the box's class (demo default 0.25).
        nms_iou: IoU above which a lower-scored box of the same class is suppressed.
        class_agnostic_nms: suppress across classes too.
        max_detections: at most this many boxes per frame go to SAM (best scores first).
        mask_threshold: SAM logit threshold for binarising masks.
        min_mask_area: masks with fewer pixels are dropped.
        mask_box_margin: mask pixels outside the detector box grown by this fraction of its size
            are removed (SAM leaking into neighbours).
        min_mask_box_iou: drop a detection whose mask's tight box has a lower IoU with the
            detector box.
        keep_largest_component: keep only the mask's largest 8-connected component.
        crop_padding: CLIP crop padding as a fraction of the box's width / height.
        crop_padding_px: extra CLIP crop padding in pixels.
        background: RGB the pixels outside the mask are set to in the CLIP crop.
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"``...
        local_files_only: never touch the network when loading.
        sam_batch: boxes per SAM decoder call.
        clip_batch: crops per CLIP call.
    """

    detector_model: str = "IDEA-Research/grounding-dino-tiny"
    segmenter_model: str = "facebook/sam-vit-base"
    clip_model: str = "openai/clip-vit-base-patch32"
    classes: tuple[str, ...] = DEFAULT_CLASSES
    box_threshold: float = 0.35
    text_threshold: float = 0.25
    nms_iou: float = 0.5
    class_agnostic_nms: bool = False
    max_detections: int = 50
    mask_threshold: float = 0.0
    min_mask_area: int = 25
    mask_box_margin: float = 0.1
    min_mask_box_iou: float = 0.3
    keep_largest_component: bool = False
    crop_padding: float = 0.1
    crop_padding_px: int = 4
    background: tuple[int, int, int] = postprocess.CLIP_MEAN_RGB
    device: str = "auto"
    local_files_only: bool = True
    sam_batch: int = 16
    clip_batch: int = 32

    def __post_init__(self):
        self.classes = tuple(self.classes)
        if not self.classes:
            raise ValueError("FoundationConfig.classes is empty: name at least one class to prompt")
        for name in ("box_threshold", "text_threshold", "nms_iou", "min_mask_box_iou"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"FoundationConfig.{name} must be in [0, 1], got {v}")
        if self.max_detections < 1 or self.sam_batch < 1 or self.clip_batch < 1:
            raise ValueError("FoundationConfig.max_detections, sam_batch and clip_batch must be >= 1")
        if self.min_mask_area < 1:
            raise ValueError(f"FoundationConfig.min_mask_area must be >= 1, got {self.min_mask_area}")
        if self.mask_box_margin < 0 or self.crop_padding < 0 or self.crop_padding_px < 0:
            raise ValueError("FoundationConfig margins and paddings must be >= 0")


# ---------------------------------------------------------------------------------------------
# The detector
# ---------------------------------------------------------------------------------------------
class FoundationDetector:
    """GroundingDINO -> SAM -> CLIP, models loaded lazily on the first :meth:`detect`.

    Args:
        config: :class:`FoundationConfig` naming the three models and the thresholds.
    """

    name = "foundation"

    def __init__(self, config: FoundationConfig | None = None):
        self.config = config or FoundationConfig()
        self._loaded = False
        self.timings: dict[str, float] = {}

    # -- loading -----------------------------------------------------------------------------
    def _device(self):
        import torch

        d = self.config.device
        if d == "auto":
            d = "cuda" if torch.cuda.is_available() else "cpu"
        return torch.device(d)

    def load(self) -> FoundationDetector:
        """Load the three models and processors (idempotent).

        Raises:
            ImportError: without ``transformers``.
            OSError: naming the model path / id that could not be loaded.
        """
        if self._loaded:
            return self
        try:
            import transformers  # noqa: F401
        except ImportError as e:  # pragma: no cover
            raise ImportError(
                "the foundation detector needs transformers: pip install 'dsg-env[models]'"
            ) from e
        from transformers import (
            AutoImageProcessor,
            AutoModel,
            AutoModelForZeroShotObjectDetection,
            AutoProcessor,
            SamModel,
            SamProcessor,
        )

        cfg = self.config
        self.device = self._device()
        lfo = cfg.local_files_only

        def _load(what, fn, path):
            try:
                with quiet_model_loading():
                    return fn(path, local_files_only=lfo)
            except Exception as e:
                raise OSError(
                    f"could not load the {what} from {path!r} (local_files_only={lfo}): {e}. "
                    "Give FoundationConfig a local directory saved with save_pretrained, or a cached hub id."
                ) from e

        self.det_processor = _load(
            "GroundingDINO processor", AutoProcessor.from_pretrained, cfg.detector_model
        )
        self.det_model = _load(
            "GroundingDINO model", AutoModelForZeroShotObjectDetection.from_pretrained, cfg.detector_model
        )
        self.sam_processor = _load("SAM processor", SamProcessor.from_pretrained, cfg.segmenter_model)
        self.sam_model = _load("SAM model", SamModel.from_pretrained, cfg.segmenter_model)
        self.clip_processor = _load(
            "CLIP image processor", AutoImageProcessor.from_pretrained, cfg.clip_model
        )
        self.clip_model = _load("CLIP model", AutoModel.from_pretrained, cfg.clip_model)
        if not hasattr(self.clip_model, "get_image_features"):
            raise OSError(f"{cfg.clip_model!r} has no get_image_features (need a CLIP-style model)")
        for m in (self.det_model, self.sam_model, self.clip_model):
            m.to(self.device).eval()
        max_len = int(getattr(self.det_model.config, "max_text_len", 256))
        self.prompts = postprocess.build_prompts(cfg.classes, self.det_processor.tokenizer, max_len)
        self._loaded = True
        return self

    # -- stages ------------------------------------------------------------------------------
    def detect_boxes(self, rgb: np.ndarray):
        """GroundingDINO over every prompt chunk, then NMS.

        Args:
            rgb: ``[H, W, 3]`` uint8.

        Returns:
            ``(boxes [N, 4] float32, scores [N] float32, classes [N] int64)`` (torch, CPU), best first,
            ``N <= max_detections``.
        """
        import torch
        from PIL import Image

        self.load()
        cfg = self.config
        H, W = rgb.shape[:2]
        image = Image.fromarray(rgb)
        all_b, all_s, all_c = [], [], []
        for chunk in self.prompts:
            inputs = self.det_processor(images=image, text=chunk.text, return_tensors="pt")
            token_class = chunk.token_class
            n_tok = inputs["input_ids"].shape[1]
            if n_tok < len(token_class):
                raise RuntimeError(
                    f"prompt tokenized to {n_tok} tokens in the processor but {len(token_class)} when packed"
                )
            if n_tok > len(token_class):  # a processor that pads the text: padding belongs to no class
                token_class = np.concatenate([token_class, np.full(n_tok - len(token_class), -1)])
            inputs = {k: v.to(self.device) for k, v in inputs.items()}
            with torch.inference_mode():
                out = self.det_model(**inputs)
            b, s, c = postprocess.grounded_postprocess(
                out.logits[0],
                out.pred_boxes[0],
                token_class,
                (H, W),
                cfg.box_threshold,
                cfg.text_threshold,
            )
            all_b.append(b)
            all_s.append(s)
            all_c.append(c)
        boxes, scores, classes = torch.cat(all_b), torch.cat(all_s), torch.cat(all_c)
        if cfg.class_agnostic_nms:
            keep = postprocess.nms(boxes, scores, cfg.nms_iou)
        else:
            keep = postprocess.batched_nms(boxes, scores, classes, cfg.nms_iou)
        keep = keep[: cfg.max_detections]
        return boxes[keep], scores[keep], classes[keep]

    def segment(self, rgb: np.ndarray, boxes) -> tuple[np.ndarray, np.ndarray]:
        """SAM masks from box prompts, best of the multimask candidates by predicted IoU.

        Args:
            rgb: ``[H, W, 3]`` uint8.
            boxes: ``[N, 4]`` pixel xyxy (N >= 1).

        Returns:
            ``(masks [N, H, W] bool, iou_scores [N] float32)``.
        """
        import torch
        from PIL import Image

        self.load()
        H, W = rgb.shape[:2]
        boxes = [[float(v) for v in b] for b in np.asarray(boxes, dtype=np.float64).reshape(-1, 4)]
        inputs = self.sam_processor(images=Image.fromarray(rgb), input_boxes=[boxes], return_tensors="pt")
        with torch.inference_mode():
            emb = self.sam_model.get_image_embeddings(inputs["pixel_values"].to(self.device))
            if not torch.is_tensor(emb):  # some versions return an output object
                emb = emb[0]
            masks, ious = [], []
            all_boxes = inputs["input_boxes"].to(self.device, dtype=emb.dtype)
            for s in range(0, len(boxes), self.config.sam_batch):
                out = self.sam_model(
                    image_embeddings=emb,
                    input_boxes=all_boxes[:, s : s + self.config.sam_batch],
                    multimask_output=True,
                )
                m = self.sam_processor.image_processor.post_process_masks(
                    out.pred_masks.cpu(),
                    inputs["original_sizes"],
                    inputs["reshaped_input_sizes"],
                    mask_threshold=self.config.mask_threshold,
                    binarize=True,
                )[0]  # [n, C, H, W]
                iou = out.iou_scores[0].float().cpu()  # [n, C]
                best = iou.argmax(dim=-1)
                ar = torch.arange(len(best))
                masks.append(torch.as_tensor(m)[ar, best].bool().numpy())
                ious.append(iou[ar, best].numpy())
        masks_np = np.concatenate(masks).reshape(len(boxes), H, W)
        return masks_np, np.concatenate(ious).astype(np.float32)

    def embed_crops(self, rgb: np.ndarray, masks: np.ndarray, boxes) -> np.ndarray:
        """CLIP features of the masked, padded crops.

        Args:
            rgb: ``[H, W, 3]`` uint8.
            masks: ``[N, H, W]`` bool.
            boxes: ``[N, 4]`` pixel boxes the crops are centred on.

        Returns:
            ``[N, F]`` float32 unit rows.
        """
        import torch
        from PIL import Image

        self.load()
        cfg = self.config
        crops = [
            Image.fromarray(
                postprocess.crop_with_mask(rgb, m, b, cfg.crop_padding, cfg.crop_padding_px, cfg.background)
            )
            for m, b in zip(masks, boxes)
        ]
        feats = []
        for s in range(0, len(crops), cfg.clip_batch):
            px = self.clip_processor(images=crops[s : s + cfg.clip_batch], return_tensors="pt")[
                "pixel_values"
            ]
            with torch.inference_mode():
                f = self.clip_model.get_image_features(pixel_values=px.to(self.device))
            if not torch.is_tensor(f):  # transformers >= 5 returns an output whose pooler is projected
                f = f.pooler_output
            feats.append(torch.nn.functional.normalize(f.float(), dim=-1).cpu().numpy())
        return np.concatenate(feats).astype(np.float32)

    # -- full path ---------------------------------------------------------------------------
    def detect(self, frame: Frame) -> list[Detection]:
        """Detections of one frame (no ground truth used).

        Args:
            frame: a :class:`~dsg_env.geometry.Frame`; only ``rgb [H, W, 3] uint8`` is read.

        Returns:
            Detections by decreasing score; ``meta`` holds ``det_box`` (the GroundingDINO box),
            ``sam_iou`` and ``class_index``.
        """
        import time

        rgb = np.asarray(frame.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"frame {frame.index}: rgb must be [H, W, 3] uint8, got {rgb.shape} {rgb.dtype}")
        cfg = self.config
        t0 = time.perf_counter()
        boxes, scores, classes = self.detect_boxes(rgb)
        t1 = time.perf_counter()
        self.timings = {"detect": t1 - t0, "segment": 0.0, "embed": 0.0}
        if len(boxes) == 0:
            return []
        masks, ious = self.segment(rgb, boxes.numpy())
        t2 = time.perf_counter()
        kept = []
        for i in range(len(boxes)):
            m = postprocess.refine_mask(
                masks[i], boxes[i].tolist(), cfg.min_mask_area, cfg.mask_box_margin, cfg.min_mask_box_iou,
                cfg.keep_largest_component,
            )  # fmt: skip
            if m is not None:
                kept.append((i, m, mask_to_box(m)))
        if not kept:
            self.timings["segment"] = t2 - t1
            return []
        feats = self.embed_crops(rgb, np.stack([k[1] for k in kept]), [k[2] for k in kept])
        t3 = time.perf_counter()
        self.timings.update(segment=t2 - t1, embed=t3 - t2)
        out = []
        for (i, m, box), f in zip(kept, feats):
            ci = int(classes[i])
            out.append(
                Detection(
                    box=box,
                    mask=m,
                    label=cfg.classes[ci],
                    score=float(scores[i]),
                    feature=f,
                    meta={
                        "det_box": tuple(float(v) for v in boxes[i]),
                        "sam_iou": float(ious[i]),
                        "class_index": ci,
                    },
                )
            )
        return out
