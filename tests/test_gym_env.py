"""The Gymnasium environment (testbed.gym_env): Gymnasium's own checker, seeded resets,
and the LPV MPC driving it exactly as `testbed run` drives the plant."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import testbed.gym_env  # noqa: F401 - registers the environment
from testbed.controllers import build_controllers
from testbed.experiment import Experiment, run_experiment

SCENARIO = "lane-change"  # the shortest built-in reference (12.8 s)


def make(**kw):
    return gym.make("testbed/SAVTracking-v0", scenario=SCENARIO, **kw).unwrapped


def test_passes_gymnasiums_checker():
    env = make()
    with warnings.catch_warnings():
        # Advisory only: a physical (unnormalised) action box and an unbounded observation.
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env, skip_render_check=True)


def test_sizes_and_units():
    env = make(preview=7)
    assert env.observation_space.shape == (6 + 2 * 7,)
    np.testing.assert_array_equal(env.action_space.high, [1.0, 3.0])  # the car's limits
    obs, info = env.reset(seed=0)
    assert obs.shape == (20,) and obs.dtype == np.float64
    # On the reference at its speed: zero errors, v - v_r = 0 to the plant's settling.
    assert abs(obs[0]) < 1e-9 and abs(obs[1]) < 1e-9
    assert obs[2] == pytest.approx(info["state"].v_mps)
    assert abs(obs[3]) < 1e-6
    np.testing.assert_allclose(obs[13:], 1.5, atol=1e-9)  # lane-change: v_r = 1.5 m/s


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, te, tr, _ = env.step(a)
        out.append(np.append(obs, r))
        if te or tr:
            break
    return out


def test_seeded_reset_is_bit_identical():
    env = make(perturb={"noise": 1.0, "mass": 1.2}, random_offset_m=0.1)
    acts = np.random.default_rng(1).uniform(-1, 1, (30, 2)) * [0.5, 1.0]
    a, b = rollout(env, 7, acts), rollout(env, 7, acts)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = rollout(env, 8, acts)  # another seed: another offset and noise
    assert not np.array_equal(a[0], c[0])


def test_lpv_actions_track_as_testbed_run():
    """The LPV MPC, wrapped as `testbed run` wraps it, fed the environment's states: the same
    rows, bit for bit, as `testbed run --controllers lpv` (same plant, same runner)."""
    _, runs = run_experiment(Experiment(scenario=SCENARIO, controllers=("lpv",)))
    env = make()
    ctrl = build_controllers(["lpv"], env.traj, env.params, plant="sav")["lpv"]
    _, info = env.reset(seed=0)
    ctrl.reset(info["state"])
    total, steps = 0.0, 0
    while True:
        cmd, _ = ctrl.step(info["t_s"], info["state"])
        _, r, te, tr, info = env.step(np.array([cmd.a_mps2, cmd.w_delta_radps]))
        total += r
        steps += 1
        if te or tr:
            break
    assert te and not tr and info["status"] == "completed"
    got, ref = env._runner.runs["agent"].rows, runs["lpv"].rows
    assert len(got) == len(ref)
    for g, e in zip(got, ref, strict=True):
        assert g[:12] == e[:12]  # state, errors and command (not the timing and status)
    # The return is the share of the reference driven well (module docstring): the LPV MPC
    # tracks to millimetres, each step's reward is then within 0.1 % of 1 / n_ref, and it
    # may take a period or two of the runner's slack beyond the reference's duration.
    assert steps == len(ref) and 0.99 < total <= (steps / env.reference_periods)


def test_clipping_and_ended_episode():
    env = make()
    env.reset(seed=0)
    _, _, _, _, info = env.step([5.0, 0.0])
    assert info["clipped"]
    assert env._runner.runs["agent"].rows[-1].a_mps2 == 1.0
    with pytest.raises(ValueError, match="not finite"):
        env.step([np.nan, 0.0])
    # Full steering to one side loses the car: terminated, and stepping on is refused.
    for _ in range(200):
        _, _, te, tr, info = env.step([0.0, 3.0])
        if te or tr:
            break
    assert te and info["status"] == "lost"
    with pytest.raises(RuntimeError, match="ended"):
        env.step([0.0, 0.0])


def test_html_render_writes_a_replay(tmp_path):
    env = make(render_mode="html", render_dir=str(tmp_path / "ep"))
    env.reset(seed=0)
    for _ in range(5):
        env.step([0.0, 0.0])
    page = env.render()
    assert page.endswith("replay.html")
    text = (tmp_path / "ep" / "replay.html").read_text()
    assert "agent" in text and "testbed replay" in text  # the run's own standalone replay
    assert (tmp_path / "ep" / "agent.csv").read_text().count("\n") == 6  # header + 5 rows


def test_the_environment_steps_with_one_blas_thread():
    """The environment's own numerics run with BLAS held to one thread (mpc.threads), in reset
    and in step, and the limit is lifted between the calls, where the agent's code runs."""
    from threadpoolctl import threadpool_info

    def blas() -> set[int]:
        return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}

    env = make()
    outside = blas()
    seen = []
    env.reset(seed=0)
    advance = env._runner.advance

    def recording(k, n):
        seen.append(blas())
        return advance(k, n)

    env._runner.advance = recording
    for _ in range(3):
        env.step(np.zeros(2))
    assert seen == [{1}] * 3
    assert blas() == outside


def test_rewards_are_bounded_shares_comparable_across_references():
    """Issue 32: the reward reached -32,000 per step within 20 steps of small random actions.
    Each step is now in (0, 1 / n_ref]; the LPV MPC's return is about 1 on references of 128
    and 252 periods (measured 1.0076 and 0.9996), small random actions' far below (0.08,
    0.04: lost early and far off)."""
    for scenario in ("lane-change", "hairpin"):
        env = gym.make("testbed/SAVTracking-v0", scenario=scenario,
                       normalize_actions=True).unwrapped
        env.reset(seed=1)
        env.action_space.seed(1)
        total, bound = 0.0, 1.0 / env.reference_periods
        while True:
            _, r, te, tr, info = env.step(0.2 * env.action_space.sample())
            assert 0.0 < r <= bound and info["stage_cost"] >= 0.0
            total += r
            if te or tr:
                break
        assert total < 0.2


def test_the_cost_reward_is_the_stage_cost():
    env = make(reward="cost")
    env.reset(seed=0)
    _, r, *_, info = env.step([0.1, 0.2])
    assert r == -info["stage_cost"] and r < 0.0
    with pytest.raises(ValueError, match="reward 'bogus'"):
        make(reward="bogus")


def test_normalised_actions_pass_the_checker_without_its_advice():
    """The checker's advice on an unnormalised box is gone with normalize_actions=True; one
    unit of action is the car's limit."""
    env = make(normalize_actions=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*symmetric and normalized.*")
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env, skip_render_check=True)
    env.reset(seed=0)
    *_, info = env.step([1.0, -1.0])
    cmd = env._runner.runs["agent"].rows[-1]
    assert not info["clipped"] and cmd is not None
    np.testing.assert_array_equal(env.action_space.high, [1.0, 1.0])


def test_stable_baselines3_accepts_the_environment():
    """RL users check an environment with Stable-Baselines3's own checker (when installed)."""
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make(normalize_actions=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        sb3_env_checker.check_env(env, warn=True)


def test_a_truncated_episode_takes_no_more_actions_and_bad_offsets_are_refused():
    """Issue 33: after truncated=True, step still took actions and time ran past the
    duration; random_offset_m=nan silently meant 0."""
    env = make(duration_s=0.3)
    env.reset(seed=0)
    truncated = [env.step([0.0, 0.0])[3] for _ in range(3)]
    assert truncated == [False, False, True]
    with pytest.raises(RuntimeError, match="truncated"):
        env.step([0.0, 0.0])
    for bad in (math.nan, -0.1, 0.6, "0.1"):
        with pytest.raises(ValueError, match="random_offset_m"):
            make(random_offset_m=bad)
