"""Round-trips and integrity errors of the released WDS and H5 formats."""

from __future__ import annotations

import json
import tarfile

import numpy as np
import pytest

from pwkit.data import (
    check_integrity,
    iter_wds_samples,
    read_clip_h5,
    read_metadata,
    validate_sample,
    write_clip_h5,
    write_wds_shards,
)
from pwkit.errors import FormatError, ShapeError


def _same(a: dict, b: dict):
    keys_a = {k for k in a if not k.startswith("__")}
    keys_b = {k for k in b if not k.startswith("__")}
    assert keys_a == keys_b
    for k in keys_a:
        if k.endswith("_initial_rgb"):
            d = np.abs(a[k].astype(int) - b[k].astype(int))
            assert b[k].dtype == np.uint8 and b[k].shape == a[k].shape and d.mean() < 6, k  # JPEG
            continue
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_golden_sample_is_valid(golden_raw):
    assert validate_sample(golden_raw) == "droid"


def test_wds_roundtrip_golden(golden_raw, tmp_path):
    paths = write_wds_shards([golden_raw], tmp_path, samples_per_shard=4, split="test")
    assert [p.name for p in paths] == ["test-rank00-000000.tar"]
    assert paths[0].parent == tmp_path / "test"
    (back,) = list(iter_wds_samples(tmp_path))
    assert back["__key__"] == golden_raw["__key__"]
    _same(golden_raw, back)
    with tarfile.open(paths[0]) as tar:
        names = tar.getnames()
    assert f"{golden_raw['__key__']}.camera_0_initial_rgb.jpg" in names
    assert f"{golden_raw['__key__']}.camera_0_scene_flows.npy" in names
    meta = json.loads((tmp_path / "metadata_rank0.json").read_text())
    assert meta["test"]["processed_count"] == 1 and meta["train"]["processed_count"] == 0


def test_wds_sharding_and_metadata(synth, tmp_path):
    from pwkit.data import synthetic_clip

    samples = [synthetic_clip(key=f"ep{i}-0:11", points_per_camera=50, rng=i) for i in range(5)]
    paths = write_wds_shards(samples, tmp_path, samples_per_shard=2, rank=3)
    assert [p.name for p in paths] == [f"train-rank03-00000{i}.tar" for i in range(3)]
    got = [s["__key__"] for s in iter_wds_samples(tmp_path)]
    assert got == [s["__key__"] for s in samples]
    assert read_metadata(tmp_path)["train"] == 5
    test_clip = synthetic_clip(key="ep9-0:11", points_per_camera=50, rng=9)
    write_wds_shards([test_clip], tmp_path, samples_per_shard=2, rank=3, split="test")
    meta = read_metadata(tmp_path)
    assert meta == {"train": 5, "test": 1}
    assert not list(tmp_path.rglob("*.tmp"))
    assert check_integrity(tmp_path).ok
    # the same clip in train and test is a leak the check names
    write_wds_shards(samples[:1], tmp_path, samples_per_shard=2, rank=3, split="test")
    rep = check_integrity(tmp_path)
    assert not rep.ok and "duplicate" in rep.reason and rep.key == "ep0-0:11"


def test_h5_roundtrip(golden_raw, tmp_path):
    path = write_clip_h5(golden_raw, tmp_path / "6f1c2a9e-3b7d-4c1e-9a55-0d2e4b8c7f10.h5")
    back = read_clip_h5(path)
    assert back["__key__"] == golden_raw["__key__"]
    _same(golden_raw, back)
    import h5py

    with h5py.File(path) as f:
        g = f["clip_000042"]
        assert g["camera_0"]["initial_rgb"].shape == (1,)
        assert g["camera_0"]["initial_depth"].dtype == np.uint16
        assert g["camera_0"]["scene_normals"].dtype == np.int8
        assert g["gripper_pose"].attrs["write_complete"]
    assert check_integrity(path).ok


def test_writer_rejects_wrong_dtype(synth, tmp_path):
    bad = dict(synth)
    bad["camera_1_scene_flows"] = bad["camera_1_scene_flows"].astype(np.float32)
    with pytest.raises(ShapeError, match=r"camera_1_scene_flows.*float16"):
        write_wds_shards([bad], tmp_path)
    bad = dict(synth)
    del bad["gripper_pose"]
    with pytest.raises(FormatError, match="gripper_pose"):
        write_wds_shards([bad], tmp_path)
    bad = dict(synth)
    bad["camera_0_scene_visibility"] = bad["camera_0_scene_visibility"][:, :10]
    with pytest.raises(ShapeError, match="camera_0_scene_visibility"):
        write_wds_shards([bad], tmp_path)
    assert not list(tmp_path.rglob("*.tar"))


def test_integrity_truncated_shard(synth, tmp_path):
    (p,) = write_wds_shards([synth], tmp_path)
    data = p.read_bytes()
    p.chmod(0o644)
    p.write_bytes(data[: len(data) // 2])
    rep = check_integrity(tmp_path)
    assert not rep.ok and rep.file == str(p)
    assert "truncated" in rep.reason or "corrupt" in rep.reason
    with pytest.raises(FormatError, match="train-rank00-000000.tar"):
        rep.raise_if_bad()


def test_integrity_corrupt_member(synth, tmp_path):
    import io

    members = []
    (p,) = write_wds_shards([synth], tmp_path)
    with tarfile.open(p) as tar:
        for info in tar.getmembers():
            data = tar.extractfile(info).read()
            if info.name.endswith("camera_1_scene_normals.npy"):
                buf = io.BytesIO()
                np.save(buf, np.zeros((11, 300, 3), np.float32))
                data = buf.getvalue()
            if info.name.endswith("camera_0_initial_rgb.jpg"):
                pass
            members.append((info.name, data))
    p.chmod(0o644)
    with tarfile.open(p, "w") as tar:
        for name, data in members:
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tar.addfile(ti, io.BytesIO(data))
    rep = check_integrity(p)
    assert not rep.ok and rep.key == synth["__key__"]
    assert "camera_1_scene_normals" in rep.reason and "int8" in rep.reason


def test_integrity_truncated_h5_and_metadata_mismatch(synth, tmp_path):
    path = write_clip_h5(synth, tmp_path / "h5" / "ep.h5")
    data = path.read_bytes()
    path.write_bytes(data[:2000])
    rep = check_integrity(tmp_path / "h5")
    assert not rep.ok and rep.file == str(path) and "H5" in rep.reason
    write_wds_shards([synth], tmp_path / "wds")
    meta = tmp_path / "wds" / "metadata_rank0.json"
    m = json.loads(meta.read_text())
    m["train"]["processed_count"] = 7
    meta.write_text(json.dumps(m))
    rep = check_integrity(tmp_path / "wds")
    assert not rep.ok and "metadata says 7" in rep.reason


def test_official_webdataset_reads_our_shards(synth, tmp_path):
    wds = pytest.importorskip("webdataset")
    (p,) = write_wds_shards([synth], tmp_path)
    (s,) = list(wds.WebDataset(str(p), shardshuffle=False))
    assert s["__key__"] == synth["__key__"]
    assert {"camera_0_initial_rgb.jpg", "camera_0_scene_flows.npy", "gripper_pose.npy"} <= set(s)


def test_typed_clip_roundtrip(golden_raw):
    from pwkit.data import Clip

    clip = Clip.from_sample(golden_raw)
    assert clip.num_steps == 11 and set(clip.cameras) == {"camera_0", "camera_1", "camera_2"}
    assert clip.cameras["camera_1"].num_points == 850
    p, c = clip.scene_points(0, cameras=["camera_0"])
    assert p.dtype == np.float32 and p.shape == (700, 3) and c.dtype == np.uint8
    n = clip.cameras["camera_0"].normals(0)
    assert np.allclose(np.linalg.norm(n, axis=-1), 1, atol=0.02)
    assert clip.cameras["camera_0"].depth_m().max() < 10
    back = clip.to_sample()
    assert set(back) == set(golden_raw)
    for k, v in golden_raw.items():
        if isinstance(v, np.ndarray):
            assert back[k] is v


def test_small_shard_warning(synth, tmp_path):
    with pytest.warns(UserWarning, match="1 MiB"):
        write_wds_shards([synth], tmp_path)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_wds_shards([synth], tmp_path / "quiet", warn_small=False)


def test_reads_shards_written_by_webdataset(synth, tmp_path):
    """Shards written the way the released converter does (wds.ShardWriter, encoder off)."""
    wds = pytest.importorskip("webdataset")
    from pwkit.data._io_wds import encode_sample

    (tmp_path / "train").mkdir()
    pattern = str(tmp_path / "train" / "train-rank00-%06d.tar")
    with wds.ShardWriter(pattern, maxsize=1e9, encoder=False, verbose=0) as w:
        w.write({"__key__": synth["__key__"], **encode_sample(synth)})
    (back,) = list(iter_wds_samples(tmp_path / "train"))
    assert back["__key__"] == synth["__key__"]
    for k, v in synth.items():
        if isinstance(v, np.ndarray) and not k.endswith("_initial_rgb"):
            np.testing.assert_array_equal(back[k], v, err_msg=k)
    assert check_integrity(tmp_path / "train").ok


def test_convert_h5_to_wds_with_manifest(tmp_path):
    import h5py

    from pwkit.data import convert_h5_to_wds, synthetic_clip, write_h5_clips

    a = [synthetic_clip(key=f"epA-{i}:{i + 11}", points_per_camera=40, rng=i) for i in (0, 11)]
    b = [synthetic_clip(key="epB-0:11", points_per_camera=40, rng=5)]
    fa = write_h5_clips(a, tmp_path / "h5" / "epA.h5")
    fb = write_h5_clips(b, tmp_path / "h5" / "epB.h5")
    man = tmp_path / "manifest.json"
    man.write_text(json.dumps({"schema_version": "wds_manifest.v1", "domain": "droid", "test_clip_keys": ["epA-11:22"]}))
    out = convert_h5_to_wds([fa, fb], tmp_path / "wds", manifest=man, samples_per_shard=8)
    assert [p.parent.name for p in out["train"]] == ["train"] and len(out["test"]) == 1
    assert read_metadata(tmp_path / "wds") == {"train": 2, "test": 1}
    assert [s["__key__"] for s in iter_wds_samples(tmp_path / "wds", split="test")] == ["epA-11:22"]
    (s,) = [s for s in iter_wds_samples(tmp_path / "wds", split="train", decode_rgb=False) if s["__key__"] == "epB-0:11"]
    with h5py.File(fb) as f:
        jpeg = bytes(np.asarray(f["0:11"]["camera_1"]["initial_rgb"][0], dtype=np.uint8))
    assert s["camera_1_initial_rgb"] == jpeg  # passed through, not re-encoded
    assert check_integrity(tmp_path / "wds").ok
