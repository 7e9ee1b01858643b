"""The scripted demonstrator, the grasp tolerance, rollouts and resumable collection."""
import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from roboart.core.observations import ObservationSet
from roboart.sim import CellConfig, load_controller, rollout, run_episode
from roboart.sim.collect import collect, episode_path, load_episode
from roboart.sim.demonstrator import ScriptedController
from roboart.sim.rollout import _run, wilson_interval


@pytest.fixture(scope="module")
def cell():
    """One cell (pybullet DIRECT, 96x96) per test module."""
    from roboart.sim import Cell, CellConfig

    c = Cell(CellConfig())
    yield c
    c.close()


def test_demonstrator_succeeds_on_a_seeded_nominal_batch(cell):
    results = [_run(cell, ScriptedController(), "nominal", s, False, False) for s in range(5)]
    assert all(r.success for r in results), [r.steps for r in results]
    assert all(r.steps < 30 for r in results)


@pytest.mark.parametrize("factor", ["table_height", "trash_can_white", "light_blue"])
def test_demonstrator_is_unaffected_by_factors(cell, factor):
    assert all(_run(cell, ScriptedController(), factor, s, False, False).success for s in range(3))


def test_success_means_lifted_and_held(cell):
    res = _run(cell, ScriptedController(), "nominal", 11, False, False)
    assert res.success and cell.attached is cell.layout.target_object
    assert cell.target_lift() >= 0.05


def test_grasp_needs_accurate_positioning(cell):
    """Closing 3 cm beside the grasp point attaches nothing; at the grasp point it attaches."""
    from roboart.sim.planner import reached, waypoint_action

    def go(pose, grip):
        for _ in range(40):
            if reached(cell, pose, grip):
                return
            cell.step(waypoint_action(cell, pose, grip), render=False)
        raise AssertionError("planner did not reach the pose")

    for offset, expect in ((0.03, False), (0.0, True)):
        cell.reset("nominal", 2, render=False)
        g = cell.target_grasp_pose()
        pose = g + np.array([offset, 0, 0, 0])
        go(pose + np.array([0, 0, 0.1, 0]), 1.0)
        go(pose, 1.0)
        go(pose, 0.0)
        assert (cell.attached is cell.layout.target_object) is expect
        go(pose + np.array([0, 0, 0.1, 0]), 0.0)
        cell.step([0, 0, 0, 0, 0], render=False)
        assert cell.success is expect


def test_chunk_controller_and_query_cap():
    class Still:
        def reset(self, seed):
            self.calls = 0

        def act(self, obs):
            self.calls += 1
            return {"type": "chunk", "actions": np.zeros((2, 5), dtype=np.float32) + [0, 0, 0, 0, 1]}

    ctrl = Still()
    res = run_episode(ctrl, "nominal", 0, CellConfig(max_queries=5), save_first_frame=True)
    assert not res.success and ctrl.calls == 5 and res.steps == 10 and res.queries == 5
    assert res.first_observation.timestep == 0


def test_rollout_result_and_first_frames(tmp_path):
    out = rollout("scripted", "candle", episodes=3, seed=40, workers=1, save_first_frames=tmp_path / "ff")
    assert {"factor", "episodes", "successes", "success_rate", "ci_low", "ci_high", "seeds"} <= set(out)
    assert out["seeds"] == [40, 41, 42] and out["successes"] == 3 and out["success_rate"] == 1.0
    assert (out["ci_low"], out["ci_high"]) == pytest.approx(wilson_interval(3, 3))
    ff = ObservationSet(tmp_path / "ff")
    assert len(ff) == 3 and ff[0].metadata["factor"] == "candle" and ff[0].episode_id == "candle-s000040"
    json.dumps(out)


def test_wilson_interval():
    lo, hi = wilson_interval(10, 20)
    assert lo == pytest.approx(0.2993, abs=1e-3) and hi == pytest.approx(0.7007, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0


def test_load_controller():
    assert isinstance(load_controller("scripted"), ScriptedController)
    from roboart.core.errors import RoboartError

    with pytest.raises(RoboartError, match="unknown policy"):
        load_controller("/nonexistent/policy.pt")


def test_collect_is_resumable_and_writes_the_documented_format(tmp_path):
    out = tmp_path / "demos"
    s1 = collect(out, 2, seed_offset=7)
    assert s1["collected"] == 2 and s1["successes"] == 2
    first = episode_path(out, 7)
    mtime = first.stat().st_mtime_ns
    (out / "episodes" / "ep_000009.npz.tmp").write_bytes(b"partial")  # a crashed write is ignored
    s2 = collect(out, 3, seed_offset=7)
    assert s2["collected"] == 1 and s2["skipped"] == 2 and s2["episodes"] == 3
    assert first.stat().st_mtime_ns == mtime
    ep = load_episode(episode_path(out, 9))
    T = len(ep["action"])
    assert ep["overhead"].shape == (T, 96, 96, 3) and ep["overhead"].dtype == np.uint8
    assert ep["wrist"].shape == (T, 96, 96, 3)
    assert ep["proprio"].shape == (T, 5) and ep["proprio"].dtype == np.float32
    assert ep["action"].shape == (T, 5) and ep["action"].dtype == np.float32
    assert ep["waypoint"].shape == (T, 4) and ep["mode"].shape == (T,) and ep["mode"].dtype == np.int8
    assert ep["mode"][0] == 0 and ep["mode"][-1] == 1 and set(np.unique(ep["mode"])) == {0, 1}
    assert ep["keypoint"].shape == (2,) and ep["success"] is True and ep["seed"] == 9 and ep["factor"] == "nominal"
    # proprio at t+1 = proprio at t + the action's deltas (actions are the ones taken)
    np.testing.assert_allclose(ep["proprio"][1:, :3], ep["proprio"][:-1, :3] + ep["action"][:-1, :3], atol=2e-3)
    obs = ObservationSet(out / "observations")
    assert len(obs) == 3 and obs.ids[0] == "nominal-s000007-t0000"
    np.testing.assert_array_equal(obs[2].images["overhead"], ep["overhead"][0])
    assert obs[2].instruction.keypoint == pytest.approx(tuple(ep["keypoint"]))
    # several timesteps of the same episodes (S_nom / S_val for edits at several time steps)
    from roboart.sim.collect import observations_at

    res = observations_at(out, tmp_path / "multi", [0, 2, 500], episodes=2)
    multi = ObservationSet(tmp_path / "multi")
    assert res == {"episodes": 2, "observations": 4, "skipped_past_end": 2, "timesteps": [0, 2, 500]}
    assert multi.ids == ["nominal-s000007-t0000", "nominal-s000007-t0002", "nominal-s000008-t0000",
                         "nominal-s000008-t0002"]
    ep7 = load_episode(episode_path(out, 7))
    np.testing.assert_array_equal(multi[1].images["wrist"], ep7["wrist"][2])
    np.testing.assert_allclose(multi[1].proprio, ep7["proprio"][2])
    # a corrupt episode file is one clear error naming it
    bad = episode_path(out, 8)
    bad.write_bytes(b"not a zip")
    from roboart.sim.config import SimError

    with pytest.raises(SimError, match="ep_000008.npz: corrupt episode file"):
        collect(out, 3, seed_offset=7)
    # same seed, collected again elsewhere: identical data
    again = collect(tmp_path / "again", 1, seed_offset=9)
    assert again["collected"] == 1
    ep2 = load_episode(episode_path(tmp_path / "again", 9))
    np.testing.assert_array_equal(ep2["overhead"], ep["overhead"])
    np.testing.assert_array_equal(ep2["action"], ep["action"])


def test_collect_in_parallel_matches_serial(tmp_path):
    collect(tmp_path / "p", 2, workers=2, seed_offset=20)
    collect(tmp_path / "s", 2, workers=1, seed_offset=20)
    for s in (20, 21):
        a, b = load_episode(episode_path(tmp_path / "p", s)), load_episode(episode_path(tmp_path / "s", s))
        np.testing.assert_array_equal(a["wrist"], b["wrist"])
        np.testing.assert_array_equal(a["action"], b["action"])


def test_waypoint_controller_from_observations_only():
    """A controller that sees only observations (keypoint + proprio) drives the planner; modes are recorded."""

    class Hover:
        def reset(self, seed):
            self.n = 0

        def act(self, obs):
            self.n += 1
            x, y, z, yaw, _ = obs.proprio
            return {"type": "waypoint", "pose": [x + 0.1, y, z - 0.05, yaw + 0.5], "gripper": 0.0}

    res = run_episode(Hover(), "nominal", 1, CellConfig(max_queries=2), record=True)
    traj = res.trajectory
    assert not res.success and res.queries == 2
    # first waypoint: reached within the action limits (0.04 m / step), then the gripper closes
    np.testing.assert_allclose(traj["waypoint"][0], [0.55, 0.0, 0.25, 0.5], atol=1e-3)
    assert np.all(np.abs(traj["action"][:, :3]) <= 0.04 + 1e-6) and np.all(np.abs(traj["action"][:, 3]) <= 0.25 + 1e-6)
    assert traj["action"][0, 4] == 1.0 and 0.0 in traj["action"][:, 4]
    assert set(np.unique(traj["mode"])) <= {0, 1}


def test_tcp_between_the_finger_pads_when_configured():
    """tcp_lateral=0.024 puts the TCP midway between the fingertips; the demonstrator still succeeds."""
    from roboart.sim import Cell

    with Cell(CellConfig(tcp_lateral=0.024)) as c:
        c.reset("nominal", 0, render=False)
        for yaw in (0.0, 0.7, -2.0):
            c.pose = np.array([0.6, 0.1, 0.05, yaw])
            c.gripper = 0.0
            c._apply_arm()
            tcp = c.tcp_pose()
            np.testing.assert_allclose(tcp, c.pose, atol=1e-3)
            tips = [np.array(c.p.getLinkState(c.robot, i, computeForwardKinematics=True)[0]) for i in (10, 13)]
            np.testing.assert_allclose((tips[0] + tips[1])[:2] / 2, tcp[:2], atol=2e-3)
        assert all(_run(c, ScriptedController(), "nominal", s, False, False).success for s in range(2))
