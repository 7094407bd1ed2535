"""A tiny, randomly initialised Qwen2.5-VL (same architecture classes, few layers, small widths)
with a small local tokenizer and image processor, saved as a model folder that the real loading
code (`from_pretrained`) reads. Used by the tests and the latency benchmark where the 7B weights
cannot be downloaded; nothing here touches the network.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SPECIAL = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
           "<|image_pad|>", "<|video_pad|>"]
WORDS = ["user", "assistant", "what", "is", "the", "friction", "coefficient", "of", "ground", "ahead",
         "?", ".", "\n", *list("0123456789")]


@dataclass(frozen=True)
class TinyQwenConfig:
    hidden_size: int = 64
    layers: int = 2
    heads: int = 4
    kv_heads: int = 2
    intermediate: int = 128
    vision_hidden: int = 32
    vision_depth: int = 2
    vision_heads: int = 2
    seed: int = 0


def build_tiny_tokenizer():
    """A word-level tokenizer with Qwen's chat/vision special tokens, digits split one per token."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {w: i for i, w in enumerate(SPECIAL + WORDS + ["[UNK]"])}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.WhitespaceSplit(), pre_tokenizers.Digits(individual_digits=True), pre_tokenizers.Punctuation(),
    ])
    return PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="[UNK]", pad_token="<|endoftext|>",
                                   eos_token="<|im_end|>", additional_special_tokens=SPECIAL)


def build_tiny_qwen(out_dir: str | Path, cfg: TinyQwenConfig = TinyQwenConfig()) -> Path:
    """Write a tiny Qwen2.5-VL model + tokenizer + image processor folder; returns its path."""
    import torch
    from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    out = Path(out_dir)
    tok = build_tiny_tokenizer()
    ids = tok.convert_tokens_to_ids
    head_dim = cfg.hidden_size // cfg.heads
    half = head_dim // 2  # multimodal RoPE splits the rotary half-dim into (t, h, w) sections
    mrope = [half - 2 * (half * 3 // 8), half * 3 // 8, half * 3 // 8]
    qcfg = Qwen2_5_VLConfig(
        text_config=dict(vocab_size=len(tok), hidden_size=cfg.hidden_size, intermediate_size=cfg.intermediate,
                         num_hidden_layers=cfg.layers, num_attention_heads=cfg.heads,
                         num_key_value_heads=cfg.kv_heads, max_position_embeddings=1024,
                         rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": mrope},
                         bos_token_id=ids("<|endoftext|>"), eos_token_id=ids("<|im_end|>"),
                         pad_token_id=ids("<|endoftext|>")),
        vision_config=dict(depth=cfg.vision_depth, hidden_size=cfg.vision_hidden,
                           intermediate_size=2 * cfg.vision_hidden,
                           num_heads=cfg.vision_heads, out_hidden_size=cfg.hidden_size, patch_size=14,
                           spatial_merge_size=2, temporal_patch_size=2, fullatt_block_indexes=[cfg.vision_depth - 1],
                           window_size=56),
        image_token_id=ids("<|image_pad|>"), video_token_id=ids("<|video_pad|>"),
        vision_start_token_id=ids("<|vision_start|>"), vision_end_token_id=ids("<|vision_end|>"),
    )
    torch.manual_seed(cfg.seed)
    model = Qwen2_5_VLForConditionalGeneration(qcfg)
    model.generation_config.pad_token_id = ids("<|endoftext|>")
    model.generation_config.eos_token_id = ids("<|im_end|>")
    model.save_pretrained(out)
    tok.save_pretrained(out)
    Qwen2VLImageProcessorPil(patch_size=14, merge_size=2, temporal_patch_size=2).save_pretrained(out)
    return out
