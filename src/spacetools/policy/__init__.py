"""The policy: a Qwen2.5-VL (tiny random-init or pretrained), its tokenizer, processor, generation and base model.

lerobot-style modules: ``configuration_policy`` (sizes), ``tokenization_policy`` (BPE + chat template),
``processing_policy`` (image-only processor), ``modeling_policy`` (build/save/load/freeze), ``generation``,
``base_corpus`` + ``pretrain`` (base-model stage), ``scoring`` (log-probabilities and loss at the target
positions only). Knows no tools: tool schemas arrive as plain dicts.
Names are resolved lazily so ``import spacetools.policy`` stays cheap.
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "PolicyConfig": "configuration_policy",
    "train_tokenizer": "tokenization_policy",
    "builtin_tokenizer_corpus": "tokenization_policy",
    "chat_template": "tokenization_policy",
    "special_token_ids": "tokenization_policy",
    "RESPONSE_TEMPLATE": "tokenization_policy",
    "ImageOnlyQwen2_5_VLProcessor": "processing_policy",
    "build_processor": "processing_policy",
    "build_tiny_qwen2_5_vl": "modeling_policy",
    "build_policy": "modeling_policy",
    "save_policy": "modeling_policy",
    "load_policy": "modeling_policy",
    "freeze_vision_tower": "modeling_policy",
    "count_parameters": "modeling_policy",
    "Generation": "generation",
    "generate": "generation",
    "encode_conversations": "generation",
    "measure_generation_throughput": "generation",
    "BaseCorpus": "base_corpus",
    "CorpusItem": "base_corpus",
    "ProbeReport": "base_corpus",
    "probe": "base_corpus",
    "BaseModelConfig": "base_config",
    "pretrain_base_model": "pretrain",
    "target_logprobs": "scoring",
    "causal_lm_loss": "scoring",
}

__all__ = [
    "RESPONSE_TEMPLATE",
    "BaseCorpus",
    "BaseModelConfig",
    "CorpusItem",
    "Generation",
    "ImageOnlyQwen2_5_VLProcessor",
    "PolicyConfig",
    "ProbeReport",
    "build_policy",
    "build_processor",
    "build_tiny_qwen2_5_vl",
    "builtin_tokenizer_corpus",
    "causal_lm_loss",
    "chat_template",
    "count_parameters",
    "encode_conversations",
    "freeze_vision_tower",
    "generate",
    "load_policy",
    "measure_generation_throughput",
    "pretrain_base_model",
    "probe",
    "save_policy",
    "special_token_ids",
    "target_logprobs",
    "train_tokenizer",
]


__getattr__ = lazy_exports(__name__, _EXPORTS)
