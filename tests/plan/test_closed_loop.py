"""The simulator oracle, the world-model adapter, the closed loop in pwkit.sim and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pwkit.errors import ConfigError, ShapeError, UnknownNameError


@pytest.fixture(scope="module")
def push_env(ik):
    import pwkit.sim as S
    from pwkit.tasks import make_task, observe_points, setup_env

    task = make_task("push", 0)
    env = S.TabletopEnv(scene=task.scene)
    setup_env(env, task, ik)
    pts, ids, cams = observe_points(env)
    yield task, env, pts, ids, cams
    env.close()


def _scripted_push(ik, env, dist=0.12):
    """Joints (31, 8): hold, then push the gripper ``dist`` along its x axis (the goal direction)."""
    q0 = env.joint_positions()
    T0 = ik.fk(q0).numpy()
    Ts = []
    for t in range(1, 31):
        T = T0.copy()
        T[:3, 3] += T0[:3, 0] * dist * min(1.0, max(0.0, (t - 3) / 25))
        Ts.append(T)
    q = ik.solve(np.stack(Ts), q0, iters=50).q.numpy()
    q[:, 7] = q0[7]
    return np.concatenate([q0[None], q])


def test_tasks_are_seeded_and_segmented(push_env, ik):
    from pwkit.tasks import TASKS, goal_for, label_points, make_task

    task, env, pts, ids, cams = push_env
    a, b = make_task("push", 3), make_task("push", 3)
    assert np.allclose(a.goal_xyz, b.goal_xyz) and a.scene == b.scene
    assert not np.allclose(make_task("push", 4).goal_xyz, a.goal_xyz)
    assert set(TASKS) >= {"push", "push_cylinder", "close_drawer"}
    with pytest.raises(UnknownNameError, match="unknown task"):
        make_task("fold_towel", 0)
    # the robot's start pose leaves the object where the scene put it
    assert np.linalg.norm(env.object_pose("target")[:2] - np.asarray(task.scene.object("target").xy)) < 0.005
    assert np.abs(env.object_pose("target")[3:5]).max() < 0.02  # upright: no roll or pitch
    g = goal_for(task, env, pts, ids)
    assert len(g.indices) > 10
    # target points sit on the box and the goal moves them by the goal offset
    centre = env.object_pose("target")[:3]
    assert np.linalg.norm(pts[g.indices] - centre, axis=1).max() < 0.07
    assert np.allclose((g.goals - pts[g.indices]).mean(0)[:2], (task.goal_xyz - centre)[:2], atol=1e-5)
    # projection labelling agrees with the pixels the points came from
    assert (label_points(pts, cams) == ids).mean() > 0.99


def test_oracle_predicts_execution_in_chunks(push_env, ik):
    from pwkit.control import SimFranka
    from pwkit.plan import SimDynamics

    task, env, pts, ids, _ = push_env
    box = env.info.object_bodies["target"]
    q = _scripted_push(ik, env)
    still = np.repeat(q[:1], 31, 0)
    dyn = SimDynamics(env, pts, ids, nthread=1)
    flows = dyn.rollout(pts, torch.as_tensor(np.stack([q, still]), dtype=torch.float32))
    assert flows.shape == (2, 31, len(pts), 3)
    sel = ids == box
    moved = flows[0, -1, sel].mean(0).numpy() - pts[sel].mean(0)
    assert np.linalg.norm(moved) > 0.03  # the push moved the box
    assert float((flows[1, -1, sel] - flows[1, 0, sel]).norm(dim=-1).max()) < 0.005  # holding did not
    static = dyn.body_ids < 0  # the table and anything welded to the world
    assert static.sum() > 100
    assert float((flows[:, -1, static] - flows[:, 0, static]).abs().max()) == 0.0
    c0 = env.object_pose("target")[:3]
    with SimFranka(env, plan_dt=2 * env.dt, settle_s=0.0) as driver:  # the executor, checks included
        driver.execute_joint_plan(q[1:])
    executed = env.object_pose("target")[:3] - c0
    predicted = (flows[0, -1, sel].mean(0) - flows[0, 0, sel].mean(0)).numpy()
    assert np.linalg.norm(predicted[:2] - executed[:2]) < 0.01, (predicted, executed)
    with pytest.raises(ShapeError, match="body_ids"):
        SimDynamics(env, pts, ids[:-1])


def test_smoke_closed_loop_push_with_the_oracle(ik):
    from pwkit.plan import MPPIConfig
    from pwkit.tasks import make_task, run_episode

    seen = []

    def on_plan(k, env, pts, res):
        seen.append((k, env.tcp_pose()[:3, 3].copy(), res.T_ee[10, :3, 3].numpy().copy(), res.flows.shape))

    import pwkit.sim as S

    task = make_task("push", 1)
    env = S.TabletopEnv(scene=task.scene)
    cfg = MPPIConfig(num_samples=6, num_iterations=2)
    r = run_episode(task, config=cfg, max_plans=1, execute_steps=10, nthread=1, ik=ik, env=env,
                    on_plan=on_plan)
    assert r.plans == len(seen) == 1 and r.steps == 10
    # executing the first chunk brought the gripper to the plan's step-10 target (servo lag only)
    assert np.linalg.norm(seen[0][2] - ik.fk(env.joint_positions())[:3, 3].numpy()) < 0.02
    env.close()
    assert len(r.plan_seconds) == r.plans and all(s > 0 for s in r.plan_seconds)
    assert r.initial_distance == pytest.approx(0.10, abs=0.02)
    assert np.isfinite(r.final_distance)
    assert r.distances == [pytest.approx(r.final_distance)]  # one per executed plan, the last = final
    j = r.to_json()
    assert set(j) >= {"task", "seed", "success", "final_distance", "plan_seconds_mean"}
    assert json.loads(json.dumps(j)) == j


def test_bench_plan_cli_writes_results(tmp_path):
    from pwkit.cli import main
    from pwkit.cli.bench import parse_seeds

    out = tmp_path / "res.json"
    rc = main(["bench", "plan", "--model", "oracle", "--tasks", "close_drawer", "--seeds", "0-0",
               "--samples", "4", "--iterations", "1", "--max-plans", "1", "--threads", "1",
               "--weights", "proximity=0.2", "--json", str(out)])  # fmt: skip
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["config"]["weights"]["proximity"] == 0.2 and res["config"]["weights"]["path"] == 0.02
    assert res["model"] == "oracle" and len(res["episodes"]) == 1
    assert set(res["tasks"]["close_drawer"]) >= {"success_rate", "final_distance_mean", "plan_seconds_mean"}
    assert 0.0 <= res["success_rate"] <= 1.0
    assert parse_seeds("3-5") == [3, 4, 5] and parse_seeds("1,7") == [1, 7]
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds("5-3")
    assert main(["bench", "plan", "--model", "nope.pt", "--json", str(out)]) == 1
    assert main(["bench", "plan", "--model", "oracle", "--weights", "reach=1", "--json", str(out)]) == 1
    assert main(["bench", "plan", "--model", "oracle", "--tasks", "juggle", "--json", str(out)]) == 1


@pytest.mark.slow
def test_bench_plan_workers_match_a_single_process(tmp_path):
    from pwkit.cli.bench import run_plan_bench

    kw = dict(samples=4, iterations=1, max_plans=1, threads=1, log=lambda _: None)
    one = run_plan_bench("oracle", ["push"], [0, 1], workers=1, **kw)
    two = run_plan_bench("oracle", ["push"], [0, 1], workers=2, **kw)
    assert [e["seed"] for e in two["episodes"]] == [0, 1] and two["config"]["workers"] == 2
    for a, b in zip(one["episodes"], two["episodes"], strict=True):  # seeded: same outcome in either process
        assert a["final_distance"] == pytest.approx(b["final_distance"], abs=1e-6)


def test_bench_plan_records_a_failing_episode_and_goes_on(monkeypatch):
    import pwkit.tasks as tasks
    from pwkit.cli.bench import run_plan_bench

    real = tasks.run_episode

    def flaky(task, **kw):
        if task.seed == 0:
            raise ConfigError("no visible point of 'target'")
        return real(task, **kw)

    monkeypatch.setattr(tasks, "run_episode", flaky)
    res = run_plan_bench("oracle", ["push"], [0, 1], samples=4, iterations=1, max_plans=1, threads=1, log=lambda _: None)
    assert "no visible point" in res["episodes"][0]["error"] and not res["episodes"][0]["success"]
    assert "error" not in res["episodes"][1] and res["tasks"]["push"]["errors"] == 1
    assert res["tasks"]["push"]["final_distance_mean"] == pytest.approx(res["episodes"][1]["final_distance"])


@pytest.mark.slow
def test_world_model_adapter_batches_candidates(ik, q_home):
    """A randomly initialised tiny PointWorld behind the Dynamics interface (wiring, not quality)."""
    import dataclasses

    from pwkit.model._api import WorldModel
    from pwkit.model._inputs import SceneSet
    from pwkit.plan import MPPIConfig, MPPIPlanner, PointGoal, WorldModelDynamics
    from pwkit.train._presets import PRESETS, make_model

    torch.manual_seed(0)
    model = make_model(dataclasses.replace(PRESETS["tiny"]), ["droid"], shuffle_orders=False)
    wm = WorldModel(model, contract={"model_contract": {"max_scene_points": 512}})
    g = torch.Generator().manual_seed(0)
    n = 200
    pts = torch.rand(n, 3, generator=g) * torch.tensor([0.2, 0.3, 0.05]) + torch.tensor([0.45, -0.15, 0.0])
    cam = {"rgb": torch.zeros(180, 320, 3, dtype=torch.uint8), "depth": torch.ones(180, 320),
           "intrinsic": torch.tensor([[300.0, 0, 160], [0, 300.0, 90], [0, 0, 1]]), "extrinsic": torch.eye(4)}
    scene = SceneSet(pts, torch.rand(n, 3, generator=g),
                     torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1), [cam])
    dyn = WorldModelDynamics(wm, scene)
    with pytest.raises(ShapeError, match="WorldModelDynamics"):
        dyn.rollout(pts[:10], torch.as_tensor(q_home, dtype=torch.float32).expand(1, 11, 8))
    goal = PointGoal.translate(pts.numpy(), np.arange(20), [0.05, 0, 0])
    calls = []
    predict = wm.predict
    wm.predict = lambda *a, **k: calls.append(tuple(a[1].shape)) or predict(*a, **k)
    cfg = MPPIConfig(num_samples=3, num_iterations=1, horizon=10)
    res = MPPIPlanner(dyn, cfg, ik=ik).plan(dyn.points, q_home, goal)
    wm.predict = predict
    assert calls == [(3, 11, 8), (1, 11, 8)]  # every candidate in one batch, then the plan itself
    assert res.flows.shape == (11, n, 3) and np.isfinite(res.cost)
    assert torch.allclose(res.flows[0], pts)
    direct = wm.predict(scene, res.joints[None].float(), max_batch=1).flows[0]
    assert torch.allclose(res.flows, direct, atol=1e-5)


def test_world_model_adapter_groups_candidates_on_cpu():
    """On the CPU the model sees at most CPU_MAX_BATCH candidates per call (cache-sized packed
    batches); on a GPU all of them; an explicit max_batch wins."""
    import types

    from pwkit.plan import WorldModelDynamics
    from pwkit.plan._model import CPU_MAX_BATCH

    seen = []

    class Stub:
        device = torch.device("cpu")

        def scene_from_observation(self, obs, keep_near=None):
            return types.SimpleNamespace(points=torch.zeros(5, 3))

        def predict(self, scene, joints, max_batch, workers=None, generator=None, with_confidence=True):
            assert not with_confidence  # the planner reads flows only: no log-variance head
            seen.append(max_batch)
            return types.SimpleNamespace(flows=torch.zeros(joints.shape[0], joints.shape[1], 5, 3))

    stub = Stub()
    q = torch.zeros(100, 11, 8)
    WorldModelDynamics(stub, None).rollout(torch.zeros(5, 3), q)
    WorldModelDynamics(stub, None).rollout(torch.zeros(5, 3), q[:7])
    WorldModelDynamics(stub, None, max_batch=50).rollout(torch.zeros(5, 3), q)
    stub.device = torch.device("cuda")  # only read, never used for tensors here
    WorldModelDynamics(stub, None).rollout(torch.zeros(5, 3), q)
    assert seen == [CPU_MAX_BATCH, 7, 50, 100]
