"""Tiny randomly initialised GroundingDINO / SAM / CLIP checkpoints, written offline with save_pretrained.

For smoke tests and benchmarks of the foundation path without weights: configs are built in code,
the GroundingDINO tokenizer is a ``BertTokenizerFast`` over the words of the class list. The outputs
are meaningless (random weights) but every shape, dtype and processing step is the real one.
"""

from __future__ import annotations

from pathlib import Path

from dsg_env.perception.text import humanize_label

__all__ = ["CLIP_DIM", "build_tiny_models"]

SPECIAL = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", ","]
CLIP_DIM = 16
TEXT_LEN = 32


def build_tiny_models(root: str | Path, classes, seed: int = 0) -> dict[str, str]:
    """Write tiny ``gdino/``, ``sam/`` and ``clip/`` checkpoints under ``root``.

    Args:
        root: output directory (created).
        classes: class names whose words make up the tokenizer vocabulary.
        seed: torch seed of the random initialisation.

    Returns:
        ``{"detector_model", "segmenter_model", "clip_model"}`` paths, ready for
        ``FoundationConfig(**paths)``. CLIP features have ``CLIP_DIM`` (16) dims.
    """
    import torch
    from transformers import (
        BertTokenizerFast,
        CLIPConfig,
        CLIPModel,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SamConfig,
        SamMaskDecoderConfig,
        SamModel,
        SamProcessor,
        SamPromptEncoderConfig,
        SamVisionConfig,
        SwinConfig,
    )
    from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
        GroundingDinoImageProcessorPil,
    )
    from transformers.models.sam.image_processing_pil_sam import SamImageProcessorPil

    root = Path(root)
    torch.manual_seed(seed)
    words = sorted({w for c in classes for w in humanize_label(c).split()})
    vocab = {w: i for i, w in enumerate(SPECIAL + words)}

    # GroundingDINO: Swin backbone with 3 output stages (+1 extra level), BERT-ish text encoder, 2 decoder layers
    swin = SwinConfig(
        window_size=7, embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], image_size=224,
        out_features=["stage2", "stage3", "stage4"], out_indices=[2, 3, 4],
    )  # fmt: skip
    text = {
        "model_type": "bert", "hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2,
        "intermediate_size": 32, "max_position_embeddings": 64, "vocab_size": len(vocab),
    }  # fmt: skip
    gcfg = GroundingDinoConfig(
        backbone_config=swin, text_config=text, d_model=32, encoder_layers=1, decoder_layers=2,
        encoder_attention_heads=2, decoder_attention_heads=2, encoder_ffn_dim=32, decoder_ffn_dim=32,
        num_queries=30, num_feature_levels=4, encoder_n_points=2, decoder_n_points=2, max_text_len=TEXT_LEN,
    )  # fmt: skip
    gdino = GroundingDinoForObjectDetection(gcfg).eval()
    tok = BertTokenizerFast(vocab=vocab, do_lower_case=True)
    gproc = GroundingDinoProcessor(
        image_processor=GroundingDinoImageProcessorPil(size={"shortest_edge": 120, "longest_edge": 160}),
        tokenizer=tok,
    )
    gdino.save_pretrained(root / "gdino")
    gproc.save_pretrained(root / "gdino")

    # SAM: 256 px input, 32-channel embeddings
    scfg = SamConfig(
        vision_config=SamVisionConfig(
            hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, image_size=256,
            patch_size=16, output_channels=32, global_attn_indexes=[1], window_size=4, mlp_dim=64, num_pos_feats=16,
        ),
        prompt_encoder_config=SamPromptEncoderConfig(hidden_size=32, image_size=256, patch_size=16),
        mask_decoder_config=SamMaskDecoderConfig(
            hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_dim=64, iou_head_hidden_dim=32
        ),
    )  # fmt: skip
    sam = SamModel(scfg).eval()
    sproc = SamProcessor(
        image_processor=SamImageProcessorPil(
            size={"longest_edge": 256}, pad_size={"height": 256, "width": 256}, mask_size={"longest_edge": 64}
        )
    )
    sam.save_pretrained(root / "sam")
    sproc.save_pretrained(root / "sam")

    # CLIP: 32 px vision tower, 16-d projection
    ccfg = CLIPConfig(
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                           image_size=32, patch_size=8),
        text_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                         vocab_size=64, max_position_embeddings=16, bos_token_id=0, eos_token_id=1, pad_token_id=1),
        projection_dim=CLIP_DIM,
    )  # fmt: skip
    clip = CLIPModel(ccfg).eval()
    clip.save_pretrained(root / "clip")
    CLIPImageProcessorPil(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32}).save_pretrained(
        root / "clip"
    )
    return {
        "detector_model": str(root / "gdino"),
        "segmenter_model": str(root / "sam"),
        "clip_model": str(root / "clip"),
    }
