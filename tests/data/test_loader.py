"""The WDS DataLoader: workers, sharding, determinism, collated shapes."""

from __future__ import annotations

import pytest
import torch

from pwkit.data import (
    WdsClipDataset,
    make_dataloader,
    synthetic_clip,
    synthetic_robot_surface,
    write_wds_shards,
)


@pytest.fixture(scope="module")
def wds_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("wds")
    clips = [synthetic_clip(key=f"ep{i:02d}-0:11", points_per_camera=150, num_cameras=2 + i % 2, rng=i) for i in range(6)]
    write_wds_shards(clips[:4], root, samples_per_shard=2)
    write_wds_shards(clips[4:], root, samples_per_shard=2, split="test")
    return root


KW = {"robot_surface": synthetic_robot_surface}


def test_loader_two_workers_eval(wds_root):
    dl = make_dataloader(wds_root, split="train", train=False, batch_size=2, num_workers=2, prepare_kwargs=KW)
    keys, n = [], 0
    for batch in dl:
        n += 1
        B = len(batch["__key__"])
        keys += batch["__key__"]
        assert batch["scene_features"].shape[:2] == (B, 1) and batch["scene_features"].shape[-1] == 31
        assert batch["robot_features"].shape[-1] == 16
        assert batch["scene_exists"].shape == batch["scene_flows"].shape[:3]
        assert torch.isclose(batch["point_weights"].sum(), torch.tensor(1.0)) or batch["weights_norm"] == 1
        assert batch["cam0_initial_rgb"].dtype == torch.uint8 and batch["cam1_exists"].all()
    assert sorted(keys) == [f"ep{i:02d}-0:11" for i in range(4)]


def test_eval_deterministic_and_train_varies(wds_root):
    a = list(WdsClipDataset(wds_root, split="test", train=False, prepare_kwargs=KW))
    b = list(WdsClipDataset(wds_root, split="test", train=False, prepare_kwargs=KW))
    assert [s["__key__"] for s in a] == ["ep04-0:11", "ep05-0:11"]
    assert all(torch.equal(x["scene_features"], y["scene_features"]) for x, y in zip(a, b, strict=True))
    ds = WdsClipDataset(wds_root, split="train", train=True, shuffle_buffer=2, prepare_kwargs=KW)
    e0 = {s["__key__"]: s["scene_features"] for s in ds}
    ds.set_epoch(1)
    e1 = {s["__key__"]: s["scene_features"] for s in ds}
    assert set(e0) == set(e1) and len(e0) == 4
    assert any(e0[k].shape != e1[k].shape or not torch.equal(e0[k], e1[k]) for k in e0)


def test_ranks_partition_shards(wds_root):
    k0 = [s["__key__"] for s in WdsClipDataset(wds_root, split="train", train=False, rank=0, world_size=2, raw=True)]
    k1 = [s["__key__"] for s in WdsClipDataset(wds_root, split="train", train=False, rank=1, world_size=2, raw=True)]
    assert len(k0) == len(k1) == 2 and not set(k0) & set(k1)


def test_skip_errors(tmp_path):
    good = synthetic_clip(key="good-0:11", points_per_camera=60)
    bad = synthetic_clip(key="bad-0:11", points_per_camera=60, rng=1)
    bad["camera_0_scene_flows"] = bad["camera_0_scene_flows"] + 10  # every point out of bounds
    bad["camera_1_scene_flows"] = bad["camera_1_scene_flows"] + 10
    write_wds_shards([bad, good], tmp_path)
    with pytest.raises(Exception, match="bad-0:11|no scene points"):
        list(WdsClipDataset(tmp_path, train=False, prepare_kwargs=KW))
    with pytest.warns(UserWarning, match="bad-0:11"):
        got = [s["__key__"] for s in WdsClipDataset(tmp_path, train=False, prepare_kwargs=KW, skip_errors=True)]
    assert got == ["good-0:11"]
