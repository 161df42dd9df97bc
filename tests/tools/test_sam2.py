"""sam2: classical accuracy on synthetic and rendered scenes, overlays, bad input, SAM/SAM2 adapters."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from spacetools.tools.accuracy import interior_click as _click
from spacetools.tools.accuracy import is_unoccluded
from spacetools.tools.sam2 import SAM2, TransformersSegmenter, mask_iou
from spacetools.toolshed.outputs import ToolOutput

tool = SAM2()


def test_click_segments_synthetic_objects(tabletop):
    for index in (0, 1):
        truth = tabletop["instance"] == index
        out = tool.segment_from_point(Image.fromarray(tabletop["rgb"]), *_click(truth))
        assert not out.error
        assert mask_iou(out.value["mask"], truth) >= 0.9
        assert 0.0 <= out.value["iou_score"] <= 1.0
        assert out.variables["segmentation_mask"] is out.value["mask"]


def test_points_on_both_shades_of_the_can_segment_the_whole_can(tabletop):
    truth = tabletop["instance"] == 1
    rows, columns = np.nonzero(truth)
    size = truth.shape[0]
    points = [
        [(columns.mean() + 0.5) / size, (rows.mean() + 0.5) / size],
        [(columns.max() - 0.5) / size, (rows.mean() + 0.5) / size],
    ]  # centre and darker rim
    out = tool.segment_from_points(tabletop["rgb"], points)
    assert mask_iou(out.value["mask"], truth) >= 0.9
    assert out.value["iou_scores"].ndim == 1 and "2 point(s)" in out.text


def test_overlay_has_green_mask_white_outline_and_red_marker(tabletop):
    truth = tabletop["instance"] == 0
    x, y = _click(truth)
    out = tool.segment_from_point(tabletop["rgb"], x, y)
    overlay = np.asarray(out.images[0]).astype(int)
    mask = out.value["mask"]
    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    inner[int(y * 128) - 4 : int(y * 128) + 5, int(x * 128) - 4 : int(x * 128) + 5] = (
        False  # away from the marker
    )
    shift = overlay[inner] - tabletop["rgb"][inner].astype(int)
    assert (shift[:, 1] > shift[:, 0]).mean() > 0.95  # tinted towards green
    outline = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert (overlay[outline] == 255).all(axis=1).mean() > 0.5
    centre = overlay[int(y * 128), int(x * 128)]
    assert centre[0] > 200 and centre[1] < 60 and centre[2] < 60


def test_rendered_scenes_unoccluded_objects_reach_iou_07(rendered_scenes):
    ious = []
    for sample, _, _ in rendered_scenes:
        observation = sample.observation
        for annotation in sample.annotations.objects:
            truth = observation.instance_mask == annotation.index
            if truth.sum() < 30 or not is_unoccluded(observation.instance_mask, annotation.index):
                continue
            out = tool.segment_from_point(observation.rgb, *_click(truth))
            ious.append(mask_iou(out.value["mask"], truth))
    assert len(ious) >= 8
    rate = float(np.mean(np.array(ious) >= 0.7))
    assert rate >= 0.9, f"IoU >= 0.7 for {rate:.0%} of {len(ious)} unoccluded objects: {np.round(ious, 2)}"


def test_classical_backend_is_fast_at_256px(rendered_scenes):
    rgb = cv2.resize(rendered_scenes[0][0].observation.rgb, (256, 256), interpolation=cv2.INTER_NEAREST)
    tool.segment_from_point(rgb, 0.5, 0.5)
    started = time.perf_counter()
    for _ in range(5):
        tool.segment_from_point(rgb, 0.5, 0.6)
    assert (time.perf_counter() - started) / 5 < 0.1


@pytest.mark.parametrize("mode", ["L", "RGBA", "P", "1"])
def test_other_image_modes_work(tabletop, mode):
    image = Image.fromarray(tabletop["rgb"]).convert(mode)
    out = tool.segment_from_point(image, 0.3, 0.5)
    assert not out.error and out.value["mask"].shape == (128, 128)


def test_tiny_and_huge_images_get_errors_a_model_can_act_on():
    out = tool.segment_from_point(Image.new("RGB", (1, 1)), 0.5, 0.5)
    assert out.error and "at least 2x2" in out.text
    huge = SAM2(max_image_pixels=1000).segment_from_point(Image.new("RGB", (100, 100)), 0.5, 0.5)
    assert huge.error and "crop or resize" in huge.text
    assert "outside the image" in tool.segment_from_point(Image.new("RGB", (9, 9)), 1.2, 0.5).text
    assert "non-empty list" in tool.segment_from_points(Image.new("RGB", (9, 9)), []).text


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_bad_input_never_raises(junk, data):
    image = data.draw(st.one_of(junk, st.just(Image.new("RGB", (16, 12)))))
    if data.draw(st.booleans()):
        out = tool.segment_from_point(image, data.draw(junk), data.draw(st.one_of(junk, st.floats(0, 1))))
    else:
        out = tool.segment_from_points(image, data.draw(junk))
    assert isinstance(out, ToolOutput) and out.text


def _tiny_prompt_and_mask_decoders() -> dict:
    """The prompt-encoder and mask-decoder sizes SAM and SAM2 share (fresh dicts for each config)."""
    return {
        "prompt_encoder_config": {"hidden_size": 32, "image_size": 64, "patch_size": 16, "mask_input_channels": 4},
        "mask_decoder_config": {"hidden_size": 32, "mlp_dim": 64, "num_hidden_layers": 2, "num_attention_heads": 2,
                                "iou_head_hidden_dim": 32},
    }


SAM2_TINY = {
    "vision_config": {
        "backbone_config": {
            "model_type": "sam2_hiera_det_model",
            "hidden_size": 8,
            "num_attention_heads": 1,
            "image_size": [64, 64],
            "patch_kernel_size": [7, 7],
            "patch_stride": [4, 4],
            "patch_padding": [3, 3],
            "query_stride": [2, 2],
            "window_positional_embedding_background_size": [4, 4],
            "num_query_pool_stages": 3,
            "blocks_per_stage": [1, 2, 1, 1],
            "embed_dim_per_stage": [8, 16, 32, 64],
            "num_attention_heads_per_stage": [1, 1, 1, 1],
            "window_size_per_stage": [4, 4, 2, 2],
            "global_attention_blocks": [2],
        },
        "backbone_channel_list": [64, 32, 16, 8],
        "backbone_feature_sizes": [[16, 16], [8, 8], [4, 4]],
        "fpn_hidden_size": 32,
    },
    **_tiny_prompt_and_mask_decoders(),
}
SAM_TINY = {
    "vision_config": {
        "hidden_size": 16,
        "output_channels": 32,
        "num_hidden_layers": 2,
        "num_attention_heads": 2,
        "intermediate_size": 32,
        "image_size": 64,
        "patch_size": 16,
        "window_size": 2,
        "global_attn_indexes": [1],
        "num_pos_feats": 16,
        "mlp_dim": 32,
    },
    **_tiny_prompt_and_mask_decoders(),
}


@pytest.mark.parametrize("family,config", [("sam2", SAM2_TINY), ("sam", SAM_TINY)])
def test_transformers_backend_runs_a_random_init_model(family, config, tabletop):
    import torch

    torch.manual_seed(0)
    segmenter = SAM2("transformers", {"family": family, "config": config})
    rgb = tabletop["rgb"][:, :96]  # non-square, to exercise resizing and padding
    out = segmenter.segment_from_points(rgb, [[0.3, 0.5], [0.6, 0.5]])
    assert not out.error, out.text
    assert out.value["mask"].shape == (128, 96) and out.value["mask"].dtype == bool
    assert out.value["iou_scores"].shape == (3,)
    assert list(out.value["iou_scores"]) == sorted(out.value["iou_scores"], reverse=True)


def test_transformers_backend_loads_a_saved_checkpoint(tmp_path, tabletop):
    import transformers

    transformers.SamModel(transformers.SamConfig(**SAM_TINY)).save_pretrained(tmp_path)
    segmenter = TransformersSegmenter(model=str(tmp_path), family="sam")
    masks, scores = segmenter.segment(tabletop["rgb"], np.array([[40.0, 64.0]]))
    assert masks.shape == (3, 128, 128) and scores.shape == (3,)
    with pytest.raises(ValueError, match="needs a model path"):
        TransformersSegmenter(family="sam")
