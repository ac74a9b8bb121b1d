"""DINOv3 ViT parity with the official dinov3 code (golden dinov3_tiny.pt)."""

from __future__ import annotations

import pytest
import torch
from _model_testutil import assert_close

from pwkit.model._dinov3 import VITL16_CONFIG, DinoVisionTransformer, imagenet_normalize


@pytest.fixture(scope="module")
def tiny(load_golden):
    return load_golden("dinov3_tiny.pt")


@pytest.fixture(scope="module")
def model(tiny):
    m = DinoVisionTransformer(**tiny["config"]).eval()
    m.load_state_dict(tiny["state_dict"], strict=True)
    return m


def test_normalisation_matches(tiny):
    x = imagenet_normalize(tiny["input_rgb_uint8_hwc"])[None]
    assert_close(x, tiny["input"], 1e-6, "input")


def test_tokens_and_rope_tables(tiny, model):
    out = tiny["outputs"]
    with torch.no_grad():
        tokens, (h, w) = model.prepare_tokens(tiny["input"])
        sin, cos = model.rope_embed(h, w)
    assert [h, w] == out["token_grid_hw"]
    assert_close(tokens, out["prepared_tokens"], 1e-5, "prepared_tokens")
    assert_close(sin, out["rope_sin"], 1e-6, "rope_sin")
    assert_close(cos, out["rope_cos"], 1e-6, "rope_cos")


def test_intermediate_layers(tiny, model):
    out = tiny["outputs"]
    with torch.no_grad():
        res = model.get_intermediate_layers(
            tiny["input"], n=tiny["layers"], return_class_token=True, return_extra_tokens=True)
        pre = model.get_intermediate_layers(tiny["input"], n=tiny["layers"], return_prenorm=True)
        patches = model.get_intermediate_layers(tiny["input"], **tiny["get_intermediate_layers_kwargs"])
    for i, (p, cls, extra) in enumerate(res):
        assert_close(p, out["intermediate_patch_tokens"][i], 1e-4, f"patch{i}")
        assert_close(cls, out["intermediate_class_tokens"][i], 1e-4, f"cls{i}")
        assert_close(extra, out["intermediate_storage_tokens"][i], 1e-4, f"storage{i}")
        assert_close(pre[i], out["intermediate_prenorm_all_tokens"][i], 1e-4, f"prenorm{i}")
    assert_close(torch.cat(patches, -1), tiny["concat_patch_tokens"], 1e-4, "concat")


def test_bias_mask_is_honoured(tiny, model):
    """The K third of the qkv bias is cancelled by the stored bias_mask buffer."""
    sd = dict(tiny["state_dict"])
    assert torch.equal(sd["blocks.0.attn.qkv.bias_mask"][64:128], torch.zeros(64))
    m2 = DinoVisionTransformer(**tiny["config"]).eval()
    sd["blocks.0.attn.qkv.bias_mask"] = torch.ones(192)
    m2.load_state_dict(sd)
    with torch.no_grad():
        a = model.get_intermediate_layers(tiny["input"], n=[0])[0]
        b = m2.get_intermediate_layers(tiny["input"], n=[0])[0]
    assert (a - b).abs().max() > 1e-4


def test_vitl16_on_meta_has_release_shapes():
    m = DinoVisionTransformer(**VITL16_CONFIG, device="meta")
    sd = m.state_dict()
    assert sd["rope_embed.periods"].shape == (16,)
    assert sd["blocks.23.mlp.fc1.weight"].shape == (4096, 1024)
    assert len(sd) == 8 + 24 * 15


def test_load_official_pth(tiny, tmp_path):
    """A DINOv3 .pth (plain state dict, possibly without bias_mask buffers) loads; bad files fail."""
    from pwkit.errors import FormatError
    from pwkit.model._dinov3 import load_dinov3_weights

    sd = {k: v for k, v in tiny["state_dict"].items() if not k.endswith("bias_mask")}
    sd["head.weight"] = torch.zeros(1)  # extra keys of other checkpoints are ignored
    torch.save(sd, tmp_path / "dinov3_tiny.pth")
    m = DinoVisionTransformer(**tiny["config"]).eval()
    load_dinov3_weights(m, tmp_path / "dinov3_tiny.pth")
    with torch.no_grad():
        out = m.get_intermediate_layers(tiny["input"], n=tiny["layers"])
    assert_close(torch.cat(out, -1), tiny["concat_patch_tokens"], 1e-4, "concat")
    torch.save({k: v for k, v in sd.items() if not k.startswith("blocks.3.")}, tmp_path / "partial.pth")
    with pytest.raises(FormatError, match="blocks.3"):
        load_dinov3_weights(m, tmp_path / "partial.pth")
