import pytest

from spacetools.policy import BaseModelConfig, PolicyConfig


def test_defaults_derive_head_dim_and_mrope_sections():
    config = PolicyConfig()
    assert config.head_dim == 32
    assert config.mrope_section == [4, 6, 6]
    assert sum(config.mrope_section) == config.head_dim // 2
    assert (config.min_pixels, config.max_pixels) == (56 * 56, 112 * 112)


@pytest.mark.parametrize(
    "values, key",
    [
        ({"hidden_size": 100, "num_heads": 3}, "hidden_size"),
        ({"num_heads": 6, "num_kv_heads": 4}, "num_kv_heads"),
        ({"num_layers": 0}, "num_layers"),
        ({"image_size": 20}, "image_size"),
        ({"vocab_size": 100}, "vocab_size"),
        ({"dtype": "int8"}, "dtype"),
        ({"hidden_sise": 64}, "hidden_sise"),
        ({"mimetic_attention": 1.5}, "mimetic_attention"),
        ({"spaced_word_similarity": 1.0}, "spaced_word_similarity"),
        ({"previous_token_head": -1}, "previous_token_head"),
        ({"previous_token_heads": 0}, "previous_token_heads"),
        ({"num_heads": 4, "num_kv_heads": 4, "hidden_size": 128, "previous_token_heads": 5}, "previous_token_heads"),
        ({"ordered_digits": 1.0}, "ordered_digits"),
    ],
)
def test_invalid_values_name_the_bad_key(values, key):
    with pytest.raises(ValueError, match=key):
        PolicyConfig.from_dict(values)


def test_base_model_config_rejects_unknown_and_bad_values():
    with pytest.raises(ValueError, match="stepz"):
        BaseModelConfig.from_dict({"stepz": 3})
    with pytest.raises(ValueError, match="batch_size"):
        BaseModelConfig.from_dict({"batch_size": 0})
    assert BaseModelConfig.from_dict({"steps": 7, "learning_rate": 1e-3}).steps == 7


def test_round_trip_through_dict():
    config = PolicyConfig(hidden_size=96, num_heads=3, num_kv_heads=1)
    assert PolicyConfig.from_dict(config.to_dict()) == config
