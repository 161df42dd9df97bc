"""Session-scoped tiny policy fixtures (no network: HF_HUB_OFFLINE is set before transformers loads)."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest

from .helpers import make_image

TINY = {"hidden_size": 64, "num_layers": 2, "num_heads": 2, "num_kv_heads": 1, "intermediate_size": 128,
        "vision_hidden_size": 32, "vision_depth": 1, "vision_num_heads": 2, "vocab_size": 1024, "max_length": 512}


@pytest.fixture(scope="session")
def tiny_config():
    from spacetools.policy import PolicyConfig

    return PolicyConfig(**TINY)


@pytest.fixture(scope="session")
def tokenizer():
    from spacetools.policy import builtin_tokenizer_corpus, train_tokenizer

    return train_tokenizer(builtin_tokenizer_corpus(1500), vocab_size=1024, model_max_length=512)


@pytest.fixture(scope="session")
def tiny_policy(tiny_config, tokenizer):
    """(model, processor); tests must not train it in place (copy first)."""
    from spacetools.policy import build_policy

    model, processor = build_policy(tiny_config, tokenizer=tokenizer)
    return model.eval(), processor


@pytest.fixture(scope="session")
def processor(tiny_policy):
    """The tiny policy's processor (the tokenizer and the image processor)."""
    return tiny_policy[1]


@pytest.fixture(scope="session")
def saved_policy_dir(tiny_policy, tmp_path_factory):
    from spacetools.policy import save_policy

    model, processor = tiny_policy
    return save_policy(model, processor, tmp_path_factory.mktemp("policy") / "tiny")


@pytest.fixture
def image():
    return make_image()
