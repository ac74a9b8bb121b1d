"""The SAM2 click-mask adapter with the real ``sam2`` package and a tiny SAM2 built here.

SAM2's released weights cannot be downloaded on these machines, so the model is SAM2.1's own
Hiera-T config (``configs/sam2.1/sam2.1_hiera_t.yaml`` of the installed package) with its widths
and depths shrunk (Hiera embed 8, 5 blocks; 32-wide neck, decoder and memory), written as a hydra
``.yaml`` into a temporary folder, built with random weights (seed 0) and saved the way SAM2
ships checkpoints (``{"model": state_dict}``). pwkit then loads it through its real code path:
``Sam2Segmenter(path, config=yaml)`` -> sam2's ``build_sam2`` -> strict weight loading ->
sam2's ``SAM2ImagePredictor``. A random model's masks mean nothing: these tests assert the
wiring (shapes, dtypes, which pixel reaches the model and in which frame, which scene points a
mask keeps, the embedding cache, the errors), never mask quality.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sam2", reason="sam2 is not installed (Meta's, by hand: environment.md step 6)")

from pwkit.control import ClickSegmenter, Sam2Segmenter, points_in_image_mask  # noqa: E402
from pwkit.errors import ConfigError, FormatError, ShapeError  # noqa: E402

#: (dotted key, value) edits that shrink SAM2.1 Hiera-T; the architecture stays the same.
TINY_EDITS = {
    "model.image_encoder.trunk.embed_dim": 8,
    "model.image_encoder.trunk.stages": [1, 1, 2, 1],
    "model.image_encoder.trunk.global_att_blocks": [3],
    "model.image_encoder.neck.d_model": 32,
    "model.image_encoder.neck.backbone_channel_list": [64, 32, 16, 8],
    "model.image_encoder.neck.position_encoding.num_pos_feats": 32,
    "model.memory_attention.d_model": 32,
    "model.memory_attention.num_layers": 1,
    "model.memory_attention.layer.d_model": 32,
    "model.memory_attention.layer.dim_feedforward": 64,
    "model.memory_attention.layer.self_attention.embedding_dim": 32,
    "model.memory_attention.layer.cross_attention.embedding_dim": 32,
    "model.memory_attention.layer.cross_attention.kv_in_dim": 16,
    "model.memory_encoder.out_dim": 16,
    "model.memory_encoder.in_dim": 32,
    "model.memory_encoder.position_encoding.num_pos_feats": 16,
    "model.memory_encoder.mask_downsampler.embed_dim": 32,
    "model.memory_encoder.fuser.layer.dim": 32,
    "model.memory_encoder.fuser.num_layers": 1,
}


@pytest.fixture(scope="module")
def tiny_sam2(tmp_path_factory):
    """(checkpoint path, config path, state dict) of a random tiny SAM2.1, built here."""
    from pathlib import Path

    import sam2
    import torch
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    torch.set_num_threads(1)
    cfg = OmegaConf.load(Path(sam2.__path__[0]) / "configs/sam2.1/sam2.1_hiera_t.yaml")
    for key, value in TINY_EDITS.items():
        OmegaConf.update(cfg, key, value, force_add=True)
    out = tmp_path_factory.mktemp("sam2")
    config = out / "sam2.1_hiera_tiny_test.yaml"
    OmegaConf.save(cfg, config)
    torch.manual_seed(0)
    model = instantiate(OmegaConf.to_container(cfg, resolve=True)["model"], _recursive_=True)
    sd = {k: v.detach().clone() for k, v in model.state_dict().items()}
    ckpt = out / "sam2.1_hiera_tiny_test.pt"
    torch.save({"model": sd}, ckpt)
    return ckpt, config, sd


@pytest.fixture(scope="module")
def sim_frame():
    """One simulated ext1 RGB-D frame of the tabletop and the pixel (u, v) of an object's centre."""
    import pwkit.sim as S
    from pwkit.geometry import project_points
    from pwkit.sense import SimCameraSource

    env = S.TabletopEnv(seed=3)
    try:
        frame = SimCameraSource(env, "ext1").read()
        centres = np.array([env.object_pose(n)[:3] for n in env.object_names()])
    finally:
        env.close()
    uv, z = project_points(centres, frame.K, frame.T_cam_world)
    inside = (
        (z > 0)
        & (uv[:, 0] >= 0)
        & (uv[:, 0] < frame.width)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] < frame.height)
    )
    assert inside.any(), "no object in view of ext1"
    u, v = np.rint(uv[np.flatnonzero(inside)[0]]).astype(int)
    return frame, (int(u), int(v))


@pytest.fixture(scope="module")
def segmenter(tiny_sam2):
    ckpt, config, _ = tiny_sam2
    return Sam2Segmenter(ckpt, config=str(config))


def test_tiny_sam2_loads_through_pwkit_and_masks_a_click_on_a_sim_image(
    tiny_sam2, segmenter, sim_frame
):
    import torch

    _, _, sd = tiny_sam2
    model = segmenter.predictor.model
    # the tiny config was built and the checkpoint's weights (not a fresh random init) are in it
    assert (
        model.image_encoder.trunk.blocks[0].dim == 8
        and model.hidden_dim == 32
        and not model.training
    )
    assert all(torch.equal(v, sd[k]) for k, v in model.state_dict().items())
    assert segmenter.transforms in ("torchvision", "pwkit")

    frame, (u, v) = sim_frame
    seen = []
    hook = model.sam_prompt_encoder.register_forward_pre_hook(
        lambda mod, args, kwargs: seen.append(kwargs["points"]), with_kwargs=True
    )
    try:
        m = segmenter.mask(frame.rgb, (u, v))
    finally:
        hook.remove()
    assert m.shape == (frame.height, frame.width) and m.dtype == bool
    # one positive click, in SAM's 1024 x 1024 input frame (x from the column, y from the row)
    coords, labels = seen[0]
    expect = [u * 1024 / frame.width, v * 1024 / frame.height]
    np.testing.assert_allclose(coords.numpy().reshape(-1, 2), [expect], rtol=1e-6)
    assert labels.tolist() == [[1]]
    # the mask returned is SAM2's best-scoring of its three
    masks, scores, _ = segmenter.predictor.predict(
        point_coords=np.array([[u, v]], np.float32),
        point_labels=np.array([1]),
        multimask_output=True,
    )
    assert masks.shape == (3, frame.height, frame.width) and scores.shape == (3,)
    np.testing.assert_array_equal(m, masks[int(np.argmax(scores))] > 0)


def test_the_image_embedding_is_computed_once_per_image_content(segmenter, sim_frame, monkeypatch):
    frame, (u, v) = sim_frame
    model = segmenter.predictor.model
    calls = []
    real = model.forward_image
    monkeypatch.setattr(model, "forward_image", lambda x: calls.append(x.shape) or real(x))
    segmenter._image_key = None
    rgb = frame.rgb.copy()
    segmenter.mask(rgb, (u, v))
    segmenter.mask(rgb, (0, 0))
    segmenter.mask(rgb.copy(), (u, v))  # same content, another array: no new embedding
    assert calls == [(1, 3, 1024, 1024)]
    rgb[: frame.height // 2] = 255 - rgb[: frame.height // 2]  # a camera refilling its buffer
    segmenter.mask(rgb, (u, v))
    assert len(calls) == 2


def test_click_segmenter_keeps_the_scene_points_inside_the_sam2_mask(
    tiny_sam2, sim_frame, monkeypatch
):
    ckpt, config, _ = tiny_sam2
    monkeypatch.setenv("PWKIT_SAM2_CHECKPOINT", str(ckpt))
    monkeypatch.setenv("PWKIT_SAM2_CONFIG", str(config))
    frame, (u, v) = sim_frame
    cam = {
        "rgb": frame.rgb,
        "depth": frame.depth,
        "intrinsic": frame.K,
        "extrinsic": frame.T_cam_world,
    }
    seg = ClickSegmenter([cam])  # "auto": SAM2, because the package and the weights are there
    assert seg.available and seg.name == "sam2" and isinstance(seg.image_segmenter, Sam2Segmenter)

    points, pix = frame.points_world()
    # the scene point at the clicked pixel
    seed = int(np.flatnonzero(pix == v * frame.width + u)[0])
    clicks = []
    real = seg.image_segmenter.mask
    monkeypatch.setattr(
        seg.image_segmenter, "mask", lambda rgb, uv: clicks.append(uv) or real(rgb, uv)
    )
    idx = seg(points, seed)
    assert clicks == [(float(u), float(v))]  # the seed point's own pixel, (column, row)

    m = real(frame.rgb, (u, v))
    expect = points_in_image_mask(points, m, frame.K, frame.T_cam_world, frame.depth)
    expect[seed] = True
    assert idx.dtype.kind == "i" and np.all(np.diff(idx) > 0)
    # this random model's mask is neither empty nor the whole image: the comparison is not vacuous
    assert 1 < len(idx) < len(points)
    np.testing.assert_array_equal(idx, np.flatnonzero(expect))
    # only pickable points are kept (the clicked one always)
    pickable = np.zeros(len(points), bool)
    pickable[::2] = True
    kept = seg(points, seed, pickable)
    np.testing.assert_array_equal(
        kept, np.flatnonzero((expect & pickable) | (np.arange(len(points)) == seed))
    )


def test_sam2_loading_errors_name_the_file_and_what_was_wrong(
    tiny_sam2, tmp_path, segmenter, sim_frame
):
    import torch

    ckpt, config, sd = tiny_sam2
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(FormatError, match=r"junk\.pt.*not a loadable SAM2 checkpoint"):
        Sam2Segmenter(junk, config=str(config))
    bare = tmp_path / "bare.pt"
    torch.save(sd, bare)  # a state dict without SAM2's {"model": ...} wrapper
    with pytest.raises(FormatError, match=r"bare\.pt.*expected a dict with key 'model'"):
        Sam2Segmenter(bare, config=str(config))
    # the tiny weights against the real Hiera-T config (the default): a mismatch, not a partial load
    with pytest.raises(
        ConfigError,
        match=r"does not match config 'configs/sam2\.1/sam2\.1_hiera_t\.yaml'.*missing keys",
    ):
        Sam2Segmenter(ckpt)
    with pytest.raises(
        ConfigError,
        match=r"'configs/sam2\.1/sam2\.1_hiera_x\.yaml' is neither a local \.yaml.*hiera_t\.yaml",
    ):
        Sam2Segmenter(ckpt, config="configs/sam2.1/sam2.1_hiera_x.yaml")
    bad_cfg = tmp_path / "broken.yaml"
    bad_cfg.write_text(config.read_text().replace("hieradet.Hiera", "hieradet.NoSuchTrunk"))
    with pytest.raises(ConfigError, match=r"broken\.yaml.*does not build a model"):
        Sam2Segmenter(ckpt, config=str(bad_cfg))
    frame, _ = sim_frame
    with pytest.raises(ConfigError, match=r"uv: expected a pixel .* inside the 320x180 image"):
        segmenter.mask(frame.rgb, (frame.width, 0))
    with pytest.raises(ConfigError, match=r"uv: expected a pixel"):
        segmenter.mask(frame.rgb, (np.nan, 3))
    with pytest.raises(ShapeError, match=r"rgb: expected \(H, W, 3\) uint8"):
        segmenter.mask(frame.rgb.astype(np.float32), (1, 1))


def test_pwkit_transforms_match_torchvision_where_it_imports():
    """Beside a CPU torch PyPI's torchvision does not import (its _C.so needs libtorch_cuda.so);
    where it does, pwkit's torch-only stand-ins must give SAM2 the same input tensor."""
    try:
        from torchvision.transforms import Normalize, Resize, ToTensor
    except Exception as e:  # a CUDA wheel beside a CPU torch raises RuntimeError
        pytest.skip(f"torchvision does not import here: {type(e).__name__}: {e}")
    from pwkit.control._sam2 import _torch_transforms_module

    ours = _torch_transforms_module()
    img = np.random.default_rng(0).integers(0, 256, (777, 1031, 3), dtype=np.uint8)
    mean, std = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
    a = Normalize(mean, std)(Resize((1024, 1024))(ToTensor()(img)))
    b = ours.Normalize(mean, std)(ours.Resize((1024, 1024))(ours.ToTensor()(img)))
    np.testing.assert_allclose(b.numpy(), a.numpy(), atol=1e-6)
