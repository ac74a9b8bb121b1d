"""WorldModel inference API on the tiny golden model."""

from __future__ import annotations

import pytest
import torch
from _model_testutil import assert_close

from pwkit.errors import ShapeError
from pwkit.model._api import WorldModel
from pwkit.model._pointworld import PointWorldModel


@pytest.fixture(scope="module")
def golden(load_golden):
    return load_golden("pointworld_tiny.pt"), load_golden("dinov3_tiny.pt")


@pytest.fixture(scope="module")
def world_model(golden):
    pw, dino = golden
    c = pw["config"]
    m = PointWorldModel(c["predictor_dim"], c["ptv3_arch"], c["domains"], ptv3_patch_size=32,
                        dinov3_config=dino["config"], shuffle_orders=False).eval()
    m.load_state_dict(pw["state_dict"])
    return WorldModel(m)


def prepared_sample(batch, i):
    ns = int(batch["scene_exists"][i, 0].sum())
    nr = int(batch["robot_exists"][i, 0].sum())
    s = {k: v[i] for k, v in batch.items() if k != "weights_norm"}
    s["scene_flows"], s["scene_features"] = s["scene_flows"][:, :ns], s["scene_features"][:, :ns]
    s["robot_flows"], s["robot_features"] = s["robot_flows"][:, :nr], s["robot_features"][:, :nr]
    s.pop("robot_exists")
    s.pop("scene_exists")
    return s, ns



def test_prepared_sample_reproduces_the_batched_forward(golden, world_model):
    """Sample 1 holds the packed-batch minimum, so alone it voxelizes as in the B = 2 golden run."""
    pw, _ = golden
    sample, ns = prepared_sample(pw["batch"], 1)
    pred = world_model.predict(sample, None)
    ref = pw["outputs"]["scene_flows"][1, :, :ns] - pw["batch"]["__shift_amount__"][1]
    assert pred.flows.shape == (1, 11, ns, 3)
    assert_close(pred.flows[0], ref, 1e-4, "flows (world)")
    assert_close(pred.confidence[0], pw["outputs"]["confidence"][1, :, :ns], 1e-4, "confidence")
    assert_close(pred.points, pw["batch"]["scene_flows"][1, 0, :ns] - pw["batch"]["__shift_amount__"][1], 1e-6)


def test_batch_of_candidates_and_chunked_rollout(golden, world_model):
    pw, _ = golden
    sample, ns = prepared_sample(pw["batch"], 0)
    rp = sample["robot_flows"] - sample["__shift_amount__"]
    rn = sample["robot_features"][..., 6:9]
    go = sample["robot_features"][:, 0, 9] > 0.5
    one = world_model.predict(sample, None, robot_points=(rp, rn), gripper_open=go)
    # 3 identical candidates, 2 per call: each equals the single prediction
    many = world_model.predict(sample, None, robot_points=(rp.expand(3, -1, -1, -1), rn.expand(3, -1, -1, -1)),
                               gripper_open=go.expand(3, -1), max_batch=2)
    for k in range(3):
        assert_close(many.flows[k], one.flows[0], 1e-5, f"candidate {k}")
    # 21 frames: two chained calls; the second starts from the first's last prediction
    rp21 = torch.cat([rp, rp[-1:].expand(10, -1, -1)])
    rn21 = torch.cat([rn, rn[-1:].expand(10, -1, -1)])
    go21 = torch.cat([go, go[-1:].expand(10)])
    long = world_model.predict(sample, None, robot_points=(rp21, rn21), gripper_open=go21)
    assert long.flows.shape == (1, 21, ns, 3) and long.confidence.shape == (1, 21, ns)
    assert_close(long.flows[:, :11], one.flows, 1e-5, "first chunk")
    assert torch.isfinite(long.flows).all()
    with pytest.raises(ShapeError, match="1 \\+ 10 k"):
        world_model.predict(sample, None, robot_points=(rp[:5], rn[:5]), gripper_open=go[:5])


@pytest.mark.slow
def test_rgbd_cameras_and_joint_trajectory(golden, world_model):
    """The camera path: back-project, voxelize, FK for a (B, T, J) batch of Franka trajectories."""
    cams = _golden_cameras(golden)
    home = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0])
    q = home.expand(2, 11, 8).clone()
    q[1, :, 0] += torch.linspace(0, 0.2, 11)
    pred = world_model.predict(cams, q)
    n = pred.points.shape[0]
    assert 100 < n <= 12000
    assert pred.flows.shape == (2, 11, n, 3) and pred.robot_points.shape[:2] == (2, 11)
    assert_close(pred.flows[:, 0], pred.points.expand(2, n, 3), 1e-5)
    assert ((pred.confidence >= -1e-6) & (pred.confidence <= 1 + 1e-6)).all()
    with pytest.raises(ShapeError, match="joints"):
        world_model.predict(cams, q[..., :7])


def test_load_model(golden, world_model, tmp_path):
    import pwkit
    from pwkit.errors import ConfigError
    from pwkit.model import checkpoint

    pw, _ = golden
    path = checkpoint.save(tmp_path / "model-best.pt", world_model.model, exp_name="t")
    wm = pwkit.load_model(path)
    assert isinstance(wm, WorldModel) and not wm.model.training
    assert wm.contract["data_contract"] == {"domains": ["droid"]}
    assert wm.contract["args"] == checkpoint.load(path).args and wm.num_robot_points == 500
    sample, ns = prepared_sample(pw["batch"], 1)
    ref = pw["outputs"]["scene_flows"][1, :, :ns] - pw["batch"]["__shift_amount__"][1]
    assert_close(wm.predict(sample, None).flows[0], ref, 1e-4, "load_model")
    with pytest.warns(DeprecationWarning, match="pwkit.load_model"):
        old = WorldModel.from_checkpoint(path)
    assert_close(old.predict(sample, None).flows[0], ref, 1e-4, "from_checkpoint")
    with pytest.raises(ConfigError, match="random-tiny"):
        pwkit.load_model(tmp_path / "missing.pt")


def test_load_model_random_tiny():
    import pwkit

    a, b = pwkit.load_model("random-tiny"), pwkit.load_model("random-tiny")
    assert a.domain == "droid" and a.max_scene_points == 2048
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)  # seeded: the same weights every time


@pytest.mark.slow
def test_bf16_autocast(golden, world_model):
    pw, _ = golden
    sample, ns = prepared_sample(pw["batch"], 1)
    ref = pw["outputs"]["scene_flows"][1, :, :ns] - pw["batch"]["__shift_amount__"][1]
    wm16 = WorldModel(world_model.model, dtype=torch.bfloat16)
    flows16 = wm16.predict(sample, None).flows[0]
    assert torch.isfinite(flows16).all()
    assert (flows16 - ref).abs().max() < 0.05  # bf16 autocast: about 1e-2 m, as the README measures


def test_feature_builders_match_the_release_layout(golden):
    """Scene (31) and robot (16) features rebuilt from points equal the official pipeline's."""
    from pwkit.model._inputs import robot_features, scene_features

    b = golden[0]["batch"]
    for i in range(2):
        ns, nr = int(b["scene_exists"][i, 0].sum()), int(b["robot_exists"][i, 0].sum())
        rp, rf = b["robot_flows"][i : i + 1, :, :nr], b["robot_features"][i : i + 1, :, :nr]
        go = rf[:, :, 0, 9] > 0.5
        sf = scene_features(b["scene_flows"][i : i + 1, 0, :ns], b["scene_features"][i, 0, :ns, 3:6][None],
                            b["scene_features"][i, 0, :ns, 6:9][None], rp, go)
        assert_close(sf, b["scene_features"][i : i + 1, :, :ns], 1e-6, "scene_features")
        assert_close(robot_features(rp, rf[..., 6:9], go), rf, 1e-6, "robot_features")


def test_two_gripper_layout_for_droid_behavior_models(golden):
    """A droid+behavior model (scene 42 / robot 17 features) predicts on a DROID observation."""
    from pwkit.model import build_model
    from pwkit.model._inputs import robot_features, scene_features

    torch.manual_seed(0)
    wm = WorldModel(build_model("tiny", 32, "droid,behavior", shuffle_orders=False).eval())
    assert wm.num_grippers == 2
    pw, _ = golden
    sample, ns = prepared_sample(pw["batch"], 1)
    rp = sample["robot_flows"] - sample["__shift_amount__"]
    rn = sample["robot_features"][..., 6:9]
    go = sample["robot_features"][:, 0, 9] > 0.5
    pred = wm.predict(sample, None, robot_points=(rp, rn), gripper_open=go)
    assert pred.flows.shape == (1, 11, ns, 3) and torch.isfinite(pred.flows).all()
    sf = scene_features(rp[None, 0, :5] * 0, torch.zeros(5, 3)[None], torch.zeros(5, 3)[None], rp[None],
                        go[None], num_grippers=2)
    assert sf.shape == (1, 1, 5, 42)
    assert torch.equal(sf[0, 0, 0, 9:31:2], go.float()) and not sf[0, 0, 0, 10:31:2].any()
    assert robot_features(rp[None], rn[None], go[None], num_grippers=2).shape[-1] == 17


def _golden_cameras(golden) -> list[dict]:
    b = golden[0]["batch"]
    shift = b["__shift_amount__"][0]
    cams = []
    for i in range(2):
        e = b[f"cam{i}_extrinsic"][0].clone()
        e[:3, 3] = e[:3, 3] + e[:3, :3] @ shift  # batch frame -> world
        cams.append({"rgb": b[f"cam{i}_initial_rgb"][0], "depth": b[f"cam{i}_initial_depth"][0],
                     "intrinsic": b[f"cam{i}_intrinsic"][0], "extrinsic": e})
    return cams


def test_predict_worker_groups_match_sequential_groups(golden):
    """Candidate groups run on worker threads give exactly the sequential result with the same
    group size and shuffle seed (grad mode is per thread: the workers must not build graphs),
    and what one call of the whole batch gives."""
    import pwkit
    from pwkit.errors import ConfigError

    model = pwkit.load_model("random-tiny")
    scene = model.scene_from_observation(_golden_cameras(golden))
    g = torch.Generator().manual_seed(0)
    q0 = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0])
    q = q0 + 0.01 * torch.randn(8, 21, 8, generator=g).cumsum(1)
    q[:, 0] = q0

    def run(workers, max_batch):
        return model.predict(scene, q, max_batch=max_batch, workers=workers,
                             generator=torch.Generator().manual_seed(7)).flows

    seq = run(1, 4)
    assert model._pools.backend == "process"  # the CPU default
    par = run(2, 8)  # two groups of 4 on two worker processes
    torch.testing.assert_close(par, seq, rtol=0, atol=0)
    model._pools.backend = "thread"
    torch.testing.assert_close(run(2, 8), seq, rtol=0, atol=0)  # on two threads
    model._pools.backend = "process"
    torch.testing.assert_close(run(1, 4), seq, rtol=0, atol=0)  # the seed fixes the shuffles
    # and the groups are voxelized and serialized in the whole batch's grid: one call of all
    # eight gives the same predictions (up to float rounding of differently sized GEMMs)
    torch.testing.assert_close(run(1, 8), seq, rtol=0, atol=1e-4)
    with pytest.raises(ConfigError, match="workers"):
        model.predict(scene, q, workers=0)
    model.close_workers()


def test_predict_without_confidence_gives_the_same_flows(golden):
    """``with_confidence=False`` (what the planner asks) skips the log-variance head only: the
    flows are bit-identical, on one group and on two worker processes."""
    import pwkit

    model = pwkit.load_model("random-tiny")
    scene = model.scene_from_observation(_golden_cameras(golden))
    q0 = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0])
    q = q0 + 0.01 * torch.randn(6, 21, 8, generator=torch.Generator().manual_seed(1)).cumsum(1)
    q[:, 0] = q0
    for workers in (1, 2):
        full, lean = (model.predict(scene, q, max_batch=3, workers=workers, with_confidence=c,
                                    generator=torch.Generator().manual_seed(3)) for c in (True, False))
        assert torch.equal(lean.flows, full.flows)
        assert lean.confidence is None and lean.log_var is None
        assert full.confidence.shape == full.log_var.shape == (6, 21, scene.points.shape[0])
    model.close_workers()


def test_predict_worker_processes_see_weight_updates_and_survive_a_dead_worker(golden):
    """A change to the weights in place (an optimizer step, ``load_state_dict``) reaches the
    worker processes (the pool restarts on the tensors' version counters), and a killed worker
    makes the prediction fall back to threads with a warning instead of failing."""
    import os
    import signal

    import pwkit
    from pwkit.model import _workers

    model = pwkit.load_model("random-tiny")
    scene = model.scene_from_observation(_golden_cameras(golden))
    q0 = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0])
    q = q0 + 0.01 * torch.randn(8, 11, 8, generator=torch.Generator().manual_seed(1)).cumsum(1)

    def run(workers):
        return model.predict(scene, q, max_batch=8, workers=workers, generator=torch.Generator().manual_seed(3)).flows

    model.start_workers(2)
    before = run(2)
    with torch.no_grad():
        model.model.dynamics_predictor.dynamics_head[-1].bias.add_(0.01)  # in place
    after = run(2)
    torch.testing.assert_close(after, run(1), rtol=0, atol=0)
    assert not torch.equal(after, before)
    pool = model._pools._pool
    assert run(2) is not None and model._pools._pool is pool  # no change: the same workers
    pids = list(model._pools._pool._processes)
    os.kill(pids[0], signal.SIGKILL)
    with pytest.warns(RuntimeWarning, match="threads"):
        fallback = run(2)
    torch.testing.assert_close(fallback, after, rtol=0, atol=0)
    assert model._pools.backend == "thread" and model._pools._pool is None
    with pytest.raises(pwkit.errors.ConfigError, match="backend"):
        _workers.WorkerPools("mpi")
