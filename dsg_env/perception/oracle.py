"""Oracle perception: detections from the simulator's ground-truth instance image, with seeded noise.

The oracle is the offline default detector. Each non-zero instance id of ``frame.instance`` whose
object id is in ``frame.instance_ids`` becomes one :class:`~dsg_env.perception.detection.Detection`:
the mask is ``instance == id``, the label is the AI2-THOR type (the part of the object id before
the first ``|``), the feature is the text embedding of the label (so semantic similarity between
detections and map objects is real, not an id comparison), and ``source_id`` keeps the object id
for debugging and evaluation only.

Structural types (``Floor``, ``Wall``, ``Ceiling``) and :attr:`OracleConfig.ignore_types` are
skipped (case-insensitive), as are masks smaller than :attr:`OracleConfig.min_mask_area` pixels
after noise.

Noise (:class:`OracleNoiseConfig`, all off by default; :meth:`OracleNoiseConfig.noisy` is a preset),
applied per object in this order: missed detection -> label confusion -> mask erosion/dilation ->
boundary noise -> minimum area -> score jitter -> feature noise; then spurious blobs are added.
Randomness is derived from ``(seed, frame.index, instance id)`` for an object and
``(seed, frame.index)`` for the spurious blobs, so a frame's detections do not depend on the call
order or on which other objects are visible.

Bad input:
    - ``frame.instance is None``: ``ValueError`` (the oracle needs ground truth).
    - instance image not ``[H, W]`` of the RGB, or not an integer dtype: ``ValueError``.
    - an instance image with no ids (all 0): ``[]`` (plus spurious blobs when enabled).
    - a non-zero id missing from ``frame.instance_ids``: ``ValueError`` by default;
      ``OracleConfig(on_unknown_id="skip")`` drops those pixels instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from dsg_env.perception.detection import Detection, mask_to_box
from dsg_env.perception.text import TextEmbedder, get_text_embedder

if TYPE_CHECKING:
    from dsg_env.geometry import Frame

__all__ = [
    "CONFUSION_GROUPS",
    "OracleConfig",
    "OracleDetector",
    "OracleNoiseConfig",
    "SPURIOUS_LABELS",
    "STRUCTURAL_TYPES",
    "confusion_table",
    "object_type",
]

#: Types the oracle never reports: the room's structure, mapped as background.
STRUCTURAL_TYPES: tuple[str, ...] = ("Floor", "Wall", "Ceiling")

#: Groups of AI2-THOR types a real detector confuses with each other (look-alikes in shape or
#: context). A confused label is drawn uniformly from the other members of the object's groups.
CONFUSION_GROUPS: tuple[tuple[str, ...], ...] = (
    ("Cup", "Mug"),
    ("Bowl", "Plate"),
    ("Pot", "Pan"),
    ("SoapBar", "SoapBottle"),
    ("Book", "Laptop"),
    ("Fork", "Spoon", "ButterKnife"),
    ("Knife", "ButterKnife"),
    ("Pen", "Pencil"),
    ("SaltShaker", "PepperShaker"),
    ("Apple", "Tomato"),
    ("Potato", "Egg"),
    ("Bottle", "WineBottle", "Vase"),
    ("CellPhone", "RemoteControl"),
    ("Sofa", "ArmChair"),
    ("DiningTable", "CoffeeTable", "SideTable"),
    ("Dresser", "Drawer", "Cabinet"),
    ("Pillow", "TeddyBear"),
    ("Towel", "HandTowel"),
    ("Television", "Laptop"),
    ("Statue", "Vase"),
)

#: Labels spurious blobs are drawn from (small household objects).
SPURIOUS_LABELS: tuple[str, ...] = (
    "Apple", "Book", "Bottle", "Bowl", "Box", "Candle", "CellPhone", "CreditCard", "Cup", "KeyChain",
    "Mug", "Newspaper", "Pen", "Pencil", "Plate", "RemoteControl", "SoapBar", "Spoon", "Statue", "Vase",
)  # fmt: skip


def confusion_table(groups=CONFUSION_GROUPS) -> dict[str, tuple[str, ...]]:
    """``type -> other types it can be confused with``, built from confusion groups."""
    table: dict[str, list[str]] = {}
    for g in groups:
        for t in g:
            lst = table.setdefault(t, [])
            lst.extend(o for o in g if o != t and o not in lst)
    return {k: tuple(v) for k, v in table.items()}


def object_type(object_id: str) -> str:
    """AI2-THOR type of an object id: the part before the first ``|`` (``"Mug|+0.1|..." -> "Mug"``)."""
    return str(object_id).split("|", 1)[0]


@dataclass
class OracleNoiseConfig:
    """Seeded noise model of the oracle detector. Every effect is off by default.

    Frames with the same index get the same draws: give each pass of a sequence its own ``seed``
    when their noise should be independent.

    Attributes:
        seed: base seed; per-object rngs derive from ``(seed, frame.index, instance id)`` (None: 0,
            or in a ``DSG`` the perception seed split from ``DSGConfig.seed``).
        miss_prob: probability an object is not detected in a frame.
        morph_prob: probability an object's mask is eroded or dilated (50/50).
        morph_max_radius: radius in pixels of the elliptical structuring element, drawn in
            ``[1, morph_max_radius]``.
        boundary_prob: probability each pixel of the mask's boundary band flips.
        boundary_width: half-width in pixels of that band (``dilate(r) ^ erode(r)``).
        spurious_rate: expected spurious detections per frame (Poisson).
        spurious_min_area: minimum area in pixels of a spurious blob (raised to the config's
            ``min_mask_area`` when smaller).
        spurious_max_area_frac: largest spurious blob as a fraction of the image area.
        spurious_score: ``(low, high)`` uniform score range of spurious detections.
        spurious_labels: labels a spurious blob draws from.
        confusion_prob: probability an object with entries in ``confusion_groups`` gets a
            confused label.
        confusion_groups: groups of mutually confusable types (:data:`CONFUSION_GROUPS`).
        score_jitter: std of Gaussian noise on the score (true detections score 1.0), clipped
            to ``[0.05, 1]``.
        feature_noise: norm (relative to the unit feature) of isotropic Gaussian noise added to the
            feature before re-normalising: per-dimension std ``feature_noise / sqrt(F)``, expected
            cosine to the clean feature about ``1 / sqrt(1 + feature_noise**2)``.
    """

    seed: int | None = None  # None: a DSG derives it from DSGConfig.seed; a detector alone uses 0
    miss_prob: float = 0.0
    morph_prob: float = 0.0
    morph_max_radius: int = 2
    boundary_prob: float = 0.0
    boundary_width: int = 1
    spurious_rate: float = 0.0
    spurious_min_area: int = 20
    spurious_max_area_frac: float = 0.01
    spurious_score: tuple[float, float] = (0.3, 0.7)
    spurious_labels: tuple[str, ...] = SPURIOUS_LABELS
    confusion_prob: float = 0.0
    confusion_groups: tuple[tuple[str, ...], ...] = CONFUSION_GROUPS
    score_jitter: float = 0.0
    feature_noise: float = 0.0

    def __post_init__(self):
        for name in ("miss_prob", "morph_prob", "boundary_prob", "confusion_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"OracleNoiseConfig.{name} must be a probability in [0, 1], got {v}")
        for name in ("spurious_rate", "score_jitter", "feature_noise"):
            if getattr(self, name) < 0:
                raise ValueError(f"OracleNoiseConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.morph_max_radius < 1 or self.boundary_width < 1:
            raise ValueError("OracleNoiseConfig.morph_max_radius and boundary_width must be >= 1")
        if not 0.0 < self.spurious_max_area_frac <= 1.0:
            raise ValueError(f"spurious_max_area_frac must be in (0, 1], got {self.spurious_max_area_frac}")
        lo, hi = self.spurious_score
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"spurious_score must be 0 <= low <= high <= 1, got {self.spurious_score}")
        if self.spurious_rate > 0 and not self.spurious_labels:
            raise ValueError("spurious_labels is empty but spurious_rate > 0")

    @property
    def enabled(self) -> bool:
        """Whether any noise effect is on."""
        return any(
            v > 0
            for v in (
                self.miss_prob, self.morph_prob, self.boundary_prob, self.spurious_rate,
                self.confusion_prob, self.score_jitter, self.feature_noise,
            )
        )  # fmt: skip

    @classmethod
    def noisy(cls, seed: int | None = None, **overrides) -> OracleNoiseConfig:
        """A moderate preset: every effect on at levels a real open-vocabulary pipeline shows."""
        base = cls(
            seed=seed,
            miss_prob=0.1,
            morph_prob=0.5,
            morph_max_radius=2,
            boundary_prob=0.3,
            boundary_width=1,
            spurious_rate=0.5,
            confusion_prob=0.1,
            score_jitter=0.1,
            feature_noise=0.3,
        )
        return replace(base, **overrides)


@dataclass
class OracleConfig:
    """Oracle detector configuration.

    Attributes:
        min_mask_area: masks with fewer pixels are dropped (after noise).
        structural_types: types never reported (room structure).
        ignore_types: further types to skip.
        on_unknown_id: ``"error"`` (default) or ``"skip"`` for instance ids missing from
            ``frame.instance_ids``.
        noise: the noise model (off by default).
        text_model_path: sentence-transformers model for label features; default bundled
            all-MiniLM-L6-v2.
        device: torch device for the text model.
    """

    min_mask_area: int = 25
    structural_types: tuple[str, ...] = STRUCTURAL_TYPES
    ignore_types: tuple[str, ...] = ()
    on_unknown_id: str = "error"
    noise: OracleNoiseConfig = field(default_factory=OracleNoiseConfig)
    text_model_path: str | None = None
    device: str = "cpu"

    def __post_init__(self):
        if self.min_mask_area < 1:
            raise ValueError(f"OracleConfig.min_mask_area must be >= 1 pixel, got {self.min_mask_area}")
        if self.on_unknown_id not in ("error", "skip"):
            raise ValueError(
                f"OracleConfig.on_unknown_id must be 'error' or 'skip', got {self.on_unknown_id!r}"
            )


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(k) & 0xFFFFFFFF for k in key]))


_SPURIOUS_KEY = 0x5B1E  # stream tag of the spurious blobs


class OracleDetector:
    """Ground-truth detector with an optional seeded noise model.

    Args:
        config: :class:`OracleConfig` (default: no noise, ``min_mask_area=25``).
        embedder: text embedder for label features (default the process-wide one).
    """

    def __init__(self, config: OracleConfig | None = None, embedder: TextEmbedder | None = None):
        self.config = config or OracleConfig()
        self.embedder = embedder or get_text_embedder(self.config.text_model_path, self.config.device)
        self._ignored = {t.lower() for t in (*self.config.structural_types, *self.config.ignore_types)}
        self._confusion = confusion_table(self.config.noise.confusion_groups)
        self.name = "oracle-noisy" if self.config.noise.enabled else "oracle"

    # ---------------------------------------------------------------------------------------
    def _check(self, frame: Frame) -> np.ndarray:
        inst = frame.instance
        if inst is None:
            raise ValueError(
                f"frame {frame.index}: no instance image; the oracle detector needs ground-truth "
                "instance ids (use the foundation detector on frames without them)"
            )
        inst = np.asarray(inst)
        H, W = frame.rgb.shape[:2]
        if inst.shape != (H, W):
            raise ValueError(
                f"frame {frame.index}: instance image shape {inst.shape} does not match rgb {(H, W)}"
            )
        if not np.issubdtype(inst.dtype, np.integer):
            raise ValueError(
                f"frame {frame.index}: instance image must be integer ids, got dtype {inst.dtype}"
            )
        return inst

    def detect(self, frame: Frame) -> list[Detection]:
        """Detections of ``frame`` from its instance image.

        Args:
            frame: a :class:`~dsg_env.geometry.Frame` with ``instance [H, W]`` int ids and
                ``instance_ids`` (id -> AI2-THOR object id).

        Returns:
            Detections ordered by instance id, then spurious ones; masks ``[H, W]`` bool, features
            ``[F]`` unit float32 text embeddings of the (possibly confused) label.
        """
        import cv2

        cfg, noise = self.config, self.config.noise
        seed = 0 if noise.seed is None else noise.seed
        inst = self._check(frame)
        H, W = inst.shape
        ids, inverse = np.unique(inst, return_inverse=True)
        inverse = inverse.reshape(H, W)
        ids_map = {int(k): v for k, v in frame.instance_ids.items()}

        unknown = [int(i) for i in ids if i != 0 and int(i) not in ids_map]
        if unknown and cfg.on_unknown_id == "error":
            raise ValueError(
                f"frame {frame.index}: instance ids {unknown[:10]} are not in frame.instance_ids "
                "(set OracleConfig(on_unknown_id='skip') to drop them)"
            )

        pending: list[tuple[np.ndarray, str, float, str | None, dict, np.random.Generator]] = []
        for k, iid in enumerate(ids):
            iid = int(iid)
            if iid == 0 or iid not in ids_map:
                continue
            oid = str(ids_map[iid])
            otype = object_type(oid)
            if not otype or otype.lower() in self._ignored:
                continue
            rng = _rng(seed, frame.index, iid)
            # Draw every random number of this object in a fixed order, whether used or not, so
            # turning one effect up does not reshuffle the others.
            u_miss, u_conf, u_morph, u_dil = rng.random(4)
            radius = int(rng.integers(1, noise.morph_max_radius + 1))
            tags = []
            if u_miss < noise.miss_prob:
                continue
            mask = inverse == k
            label = otype
            if u_conf < noise.confusion_prob and otype in self._confusion:
                label = str(rng.choice(self._confusion[otype]))
                tags.append("confused")
            if u_morph < noise.morph_prob:
                kern = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
                op = cv2.dilate if u_dil < 0.5 else cv2.erode
                mask = op(mask.astype(np.uint8), kern).astype(bool)
                tags.append("dilated" if u_dil < 0.5 else "eroded")
            if noise.boundary_prob > 0:
                mask = self._boundary_noise(mask, noise.boundary_width, noise.boundary_prob, rng, cv2)
                tags.append("boundary")
            pending.append((mask, label, 1.0, oid, {"noise": tags}, rng))

        n_spurious = (
            int(_rng(seed, frame.index, _SPURIOUS_KEY).poisson(noise.spurious_rate))
            if (noise.spurious_rate > 0)
            else 0
        )
        if n_spurious:
            srng = _rng(seed, frame.index, _SPURIOUS_KEY, 1)
            for _ in range(n_spurious):
                mask = self._blob(H, W, srng, cv2)
                label = str(srng.choice(noise.spurious_labels))
                score = float(srng.uniform(*noise.spurious_score))
                pending.append((mask, label, score, None, {"noise": ["spurious"]}, srng))

        kept = [p for p in pending if np.count_nonzero(p[0]) >= cfg.min_mask_area]
        if not kept:
            return []
        feats = self.embedder.embed([p[1] for p in kept])
        out = []
        for (mask, label, score, oid, meta, rng), f in zip(kept, feats):
            if noise.score_jitter > 0 and oid is not None:
                score = float(np.clip(score - abs(rng.normal(0.0, noise.score_jitter)), 0.05, 1.0))
            f = np.array(f, dtype=np.float32)
            if noise.feature_noise > 0:
                f = f + rng.normal(0.0, noise.feature_noise / np.sqrt(f.size), size=f.shape).astype(
                    np.float32
                )
                f /= max(float(np.linalg.norm(f)), 1e-12)
            out.append(
                Detection(
                    box=mask_to_box(mask),
                    mask=mask,
                    label=label,
                    score=score,
                    feature=f,
                    source_id=oid,
                    meta=meta,
                )
            )
        return out

    # ---------------------------------------------------------------------------------------
    @staticmethod
    def _boundary_noise(
        mask: np.ndarray, width: int, prob: float, rng: np.random.Generator, cv2
    ) -> np.ndarray:
        """Flip each pixel of the band ``dilate(width) ^ erode(width)`` with probability ``prob``."""
        m8 = mask.astype(np.uint8)
        kern = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * width + 1, 2 * width + 1))
        band = cv2.dilate(m8, kern).astype(bool) & ~cv2.erode(m8, kern).astype(bool)
        flip = band & (rng.random(mask.shape) < prob)
        return mask ^ flip

    def _blob(self, H: int, W: int, rng: np.random.Generator, cv2) -> np.ndarray:
        """A random filled ellipse whose area lies in ``[spurious_min_area, max_area_frac * H * W]``."""
        noise = self.config.noise
        lo = max(noise.spurious_min_area, self.config.min_mask_area)
        hi = max(lo, noise.spurious_max_area_frac * H * W)
        area = rng.uniform(lo, hi)
        aspect = rng.uniform(0.5, 2.0)
        a = np.sqrt(area * aspect / np.pi)  # semi-axes with pi * a * b = area
        b = area / (np.pi * a)
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        angle = rng.uniform(0, 180)
        img = np.zeros((H, W), dtype=np.uint8)
        axes = (max(1, int(round(a))), max(1, int(round(b))))
        cv2.ellipse(img, (int(cx), int(cy)), axes, angle, 0, 360, 1, thickness=-1)
        return img.astype(bool)
