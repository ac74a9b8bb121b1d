"""`pwkit samples`: the sample set is complete, calibrated as documented, and seed-reproducible."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

# The tiny test set makes shards far below the official loader's 1 MiB minimum, on purpose.
pytestmark = pytest.mark.filterwarnings("ignore:.*under 1 MiB")


def _small():
    from pwkit.sim import SampleConfig

    return dataclasses.replace(SampleConfig(), episodes=1, clips=4, clips_per_scene=2,
                               max_points=200, video_size=(160, 90), samples_per_shard=2,
                               test_fraction=0.5)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    from pwkit.sim import generate_samples

    out = tmp_path_factory.mktemp("samples")
    manifest = generate_samples(out, seed=3, config=_small(), log=None)
    return out, manifest


@pytest.mark.slow
def test_sample_set_contents(generated):
    from pwkit.data import iter_wds_samples, read_metadata
    from pwkit.data.droid import (
        camera_extrinsic,
        find_droid_episodes,
        read_droid_episode,
        read_droid_ground_truth,
    )

    out, manifest = generated
    assert json.loads((out / "MANIFEST.json").read_text())["seed"] == 3
    assert sum(manifest["clips"].values()) == 4 and manifest["clips"]["test"] > 0
    counts = read_metadata(out / "wds")
    assert counts == manifest["clips"]
    samples = list(iter_wds_samples(out / "wds"))
    assert len(samples) == 4 and len({s["__key__"] for s in samples}) == 4
    (ep_dir,) = find_droid_episodes(out / "droid")
    ep = read_droid_episode(ep_dir)
    truth, arrays = read_droid_ground_truth(ep_dir)
    assert 3.0 <= ep.n_frames / ep.hz <= 5.0
    assert {c.role for c in ep.cameras.values()} == {"ext1", "ext2", "wrist"}
    for s, c in ep.cameras.items():
        t = truth["cameras"][s]
        E_true = np.array(t["extrinsic"])
        np.testing.assert_allclose(c.K_left, np.array(t["intrinsic"]), atol=1e-4)
        assert c.left.shape[1:3] == (90, 160)
        # Metadata calibration = truth perturbed by 3 cm / 3 degrees.
        E_meta = camera_extrinsic(np.array(ep.metadata[f"{c.role}_cam_extrinsics"]))
        A, B = np.linalg.inv(E_meta), np.linalg.inv(E_true)
        assert np.linalg.norm(A[:3, 3] - B[:3, 3]) == pytest.approx(0.03, abs=1e-6)
        ang = np.degrees(np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)))
        assert ang == pytest.approx(3.0, abs=1e-4)
        assert arrays[f"{s}_depth_mm"].shape == (ep.n_frames, 180, 320)


@pytest.mark.slow
def test_generation_is_reproducible(generated, tmp_path):
    from pwkit.cli import main

    out, _ = generated
    rc = main(["samples", "--out", str(tmp_path), "--seed", "3", "--episodes", "0", "--clips", "4",
               "--max-points", "200", "--clips-per-scene", "2", "--h5", "--quiet"])
    assert rc == 0
    # Same seed: the clips equal those of the first run except for the config-dependent split
    # and shard layout, so compare sample by sample.
    from pwkit.data import iter_wds_samples

    a = {s["__key__"]: s for s in iter_wds_samples(out / "wds")}
    b = {s["__key__"]: s for s in iter_wds_samples(tmp_path / "wds")}
    assert set(a) == set(b)
    for k in a:
        for name in a[k]:
            if isinstance(a[k][name], np.ndarray):
                np.testing.assert_array_equal(a[k][name], b[k][name], err_msg=f"{k} {name}")
    # --h5 wrote the same clips in the released H5 layout.
    from pwkit.data import iter_h5_clips

    h5 = {}
    for path in sorted((tmp_path / "h5").rglob("*.h5")):
        h5.update({s["__key__"]: s for s in iter_h5_clips(path)})
    assert set(h5) == set(b)
    for k in h5:
        np.testing.assert_array_equal(h5[k]["camera_0_scene_flows"], b[k]["camera_0_scene_flows"])


@pytest.mark.slow
def test_droid_episode_is_reproducible(generated):
    from pwkit.data.droid import find_droid_episodes, read_droid_episode, read_droid_ground_truth
    from pwkit.sim import simulate_droid_episode

    out, _ = generated
    (ep_dir,) = find_droid_episodes(out / "droid")
    disk = read_droid_episode(ep_dir, load_video=False, video_size=(160, 90))
    _, arrays_disk = read_droid_ground_truth(ep_dir)
    ep, _, arrays, rel = simulate_droid_episode(3 * 1000 + 0, config=_small())
    assert ep.uuid == disk.uuid and ep_dir.as_posix().endswith(rel.as_posix())
    np.testing.assert_array_equal(ep.joint_positions, disk.joint_positions)
    np.testing.assert_array_equal(ep.cartesian_position, disk.cartesian_position)
    for s, c in ep.cameras.items():
        np.testing.assert_array_equal(c.extrinsics_left, disk.cameras[s].extrinsics_left)
    for k, v in arrays.items():
        np.testing.assert_array_equal(v, arrays_disk[k], err_msg=k)


def test_skill_weights_choose_the_mix():
    from pwkit.cli.samples import _parse_weights
    from pwkit.errors import ConfigError
    from pwkit.sim import SampleConfig
    from pwkit.sim._samples import _pick_skill

    class _Env:  # what _pick_skill reads: a loose object, no drawer
        class scene:  # noqa: N801
            objects = [type("O", (), {"kind": "box", "name": "obj0"})()]

    w = _parse_weights("push=1, near_miss=3,open_drawer=5")
    assert w == (("push", 1.0), ("near_miss", 3.0), ("open_drawer", 5.0))
    SampleConfig(skill_weights=w)
    rng = np.random.default_rng(0)
    picks = [_pick_skill(_Env, rng, dict(w)) for _ in range(400)]
    assert set(picks) == {"push", "near_miss"}  # no drawer here, so open_drawer is skipped
    assert 0.65 < picks.count("near_miss") / 400 < 0.85
    assert _pick_skill(_Env, rng, {"open_drawer": 1.0}) is None  # the scene is skipped
    for bad in ("push", "push=x", ""):
        with pytest.raises(ConfigError, match="--skill-weights"):
            _parse_weights(bad)
    with pytest.raises(ConfigError, match="unknown or repeated"):
        SampleConfig(skill_weights=(("jump", 1.0),))
    with pytest.raises(ConfigError, match="positive sum"):
        SampleConfig(skill_weights=(("push", 0.0),))
