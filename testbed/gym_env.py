"""A Gymnasium environment of the car: the testbed's MuJoCo plant and references, one agent.

    pip install -e ".[gym]"

    import gymnasium as gym
    import testbed.gym_env  # registers testbed/SAVTracking-v0
    env = gym.make("testbed/SAVTracking-v0", scenario="hairpin")

It is `testbed run` with the agent as the one controller: the same plant (``sav`` or
``ideal``, with ``perturb`` as ``--perturb`` takes it), the same start state and the same
runner deciding, period after period, whether the car is lost or has completed the reference
(testbed.runner). One ``step`` is one control period (0.1 s, 50 physics steps).

Observation (float64, ``6 + 2 * preview`` entries)
===================================================

=========================  ======  ==============================================================
entry                      unit    meaning
=========================  ======  ==============================================================
0  e_y                     m       lateral error of the rear axle, positive left of the reference
1  e_psi                   rad     heading error psi - psi_r(s)
2  v                       m/s     speed
3  v - v_r                 m/s     speed error against the reference's speed at s
4  delta                   rad     steering angle (bicycle)
5  yaw rate                rad/s   measured yaw rate
6 .. 5+P  kappa_j          1/m     the reference's curvature at s_j, j = 0..P-1
6+P .. 5+2P  v_r,j         m/s     the reference's speed at s_j
=========================  ======  ==============================================================

s is the projection of the car on the reference and s_j follows the reference's own time law
from it, T_s apart (the MPC's horizon, mpc.reference.horizon.path_horizon). With ``perturb`` noise
the observation is computed from the noisy measurement, seeded by ``reset(seed=...)``.

Action: (a, w_delta) in m/s^2 and rad/s, a float64 box at the car's limits (|a| <= 1,
|w_delta| <= 3); an action outside it is clipped (``info["clipped"]``). With
``normalize_actions=True`` the box is [-1, 1]^2 (what Gymnasium's checker and most RL libraries
ask for), each entry a fraction of its limit.

Reward (``reward="share"``, the default): the stage cost J = e' Q e + u' R u of the LPV MPC
(eq. 17), of the state the action led to and of the action, with e = S^-1 (x - x_ref) the
scaled error of x = (e_y, e_psi, v, delta) from x_ref = (0, 0, v_r, L kappa), u = T_s (a,
w_delta) in eq. (11) units, and Q, R, S those of the parameter set (``params``, default the
tuned one), made a share of the reference:

    r = 1 / (1 + J / J_box) / n_ref

J_box is the stage cost of an error at the edge of the MPC's error box (``params.e_max``:
10 cm, 0.5 rad, 0.1 m/s, 0.1 rad), so a step's 1 / (1 + J / J_box) is in (0, 1], 1/2 at the
box's edge; n_ref the reference's periods (its duration over T_s). Every step's reward is in
(0, 1 / n_ref], and an episode's return is the share of the reference driven well: about 1 for
a car that tracks the whole reference to millimetres, whatever its length, and less for a car
that is lost early or far off. ``reward="cost"`` gives -J itself (the paper's units, before
issue 32 the only reward: -32,000 for a few small random actions). ``info["stage_cost"]``
always holds J.

Episode end: ``terminated`` when the runner says the car completed the reference, was lost
(beyond the scenario's error bounds, or no projection) or its plant failed (``info["status"]``,
``info["error"]``); ``truncated`` when the duration (``duration_s``, default the reference's
with the runner's slack) runs out first. ``info["state"]`` is the full measured state
(testbed.plant.VehicleState), as a controller of `testbed run` receives it, and ``info["t_s"]``
the time.

``reset(seed=...)`` is bit-identical for a seed: it rebuilds the plant and draws the sensor
noise and the initial lateral offset (uniform within ``random_offset_m``, default 0) from the
seed. ``render_mode="html"``: ``render()`` writes the episode so far as a result folder (the
agent's CSV, summary.json, reference.csv) with its standalone meshcat replay, and returns the
replay's path (the folder: ``render_dir``, default a new temporary one).
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mpc.controller import Command, Fallback, Status, StepResult
from mpc.frenet import FrenetError
from mpc.reference.horizon import path_horizon
from mpc.threads import one_thread
from testbed.experiment import Experiment, build_reference, prepare
from testbed.perturb import Perturbation, add_noise
from testbed.runner import Runner, RunStatus

ENV_ID = "testbed/SAVTracking-v0"
AGENT = "agent"  # the agent's name in the runner, its CSV and the replay
REWARDS = ("share", "cost")  # the rewards on offer (module docstring)


class _Agent:
    """The runner's controller: it returns the action the environment was given."""

    name = AGENT

    def __init__(self) -> None:
        self.command = Command(0.0, 0.0)

    def reset(self, state=None) -> None:
        self.command = Command(0.0, 0.0)

    def step(self, t_s, state):
        return self.command, StepResult(
            status=Status.OPTIMAL, fallback=Fallback.NONE, solve_time_ms=0.0,
            step_time_ms=0.0, iterations=0, s_m=math.nan, e_y_m=math.nan,
            e_psi_rad=math.nan, v_ref_mps=math.nan)


class SAVTrackingEnv(gym.Env):
    """Track a reference with the MuJoCo car (module docstring)."""

    metadata: ClassVar[dict] = {"render_modes": ["html"], "render_fps": 10}

    def __init__(self, scenario: str = "paper", trajectory: str | None = None,
                 plant: str = "sav", params: str = "tuned", preview: int = 10,
                 perturb: dict | None = None, duration_s: float | None = None,
                 random_offset_m: float = 0.0, render_mode: str | None = None,
                 render_dir: str | None = None, reward: str = "share",
                 normalize_actions: bool = False) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: choose from "
                             f"{self.metadata['render_modes']} or None")
        if preview < 1:
            raise ValueError(f"preview {preview}: at least 1 point")
        if reward not in REWARDS:
            raise ValueError(f"reward {reward!r}: choose from {', '.join(REWARDS)}")
        self.reward_kind, self.normalize_actions = reward, bool(normalize_actions)
        pert = dict(perturb or {})
        self._noise = Perturbation(**pert).noise
        # The runner sees the true state; the environment adds the noise to what it observes.
        pert.pop("noise", None)
        self._exp = Experiment(scenario=scenario, trajectory=trajectory, plant=plant,
                               params=params, perturb=pert, duration_s=duration_s,
                               controllers=(AGENT,))
        self._reference = build_reference(self._exp)
        self._setup = prepare(self._exp, self._reference, build=False)
        self.traj, p = self._setup.trajectory, self._setup.params
        self.params, self.preview = p, int(preview)
        from testbed.perturb import LIMITS

        lo, hi = 0.0, LIMITS["offset_m"][1]  # --perturb offset_m's bound, as a half-width
        if not (isinstance(random_offset_m, int | float) and lo <= random_offset_m <= hi):
            raise ValueError(f"random_offset_m {random_offset_m!r}: a half-width in m from "
                             f"{lo:g} to {hi:g}")
        self.random_offset_m = float(random_offset_m)
        cfg = self._setup.config
        self._limits = np.array([cfg.a_max_mps2, cfg.w_max_radps])
        box = np.ones(2) if self.normalize_actions else self._limits
        self.action_space = spaces.Box(-box, box, dtype=np.float64)
        n_obs = 6 + 2 * self.preview
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float64)
        self._q, self._r = np.asarray(p.q), np.asarray(p.r)
        self._s = np.asarray(p.scaling)
        edge = np.asarray(p.e_max[:4]) / self._s
        self.stage_cost_box = float(edge @ (self._q * edge))  # J_box (module docstring)
        self.reference_periods = max(1, math.ceil(self.traj.duration_s / p.ts - 1e-9))
        self.render_mode = render_mode
        self._render_dir = render_dir
        self._runner: Runner | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        offset = (float(rng.uniform(-self.random_offset_m, self.random_offset_m))
                  if self.random_offset_m > 0 else 0.0)
        plant_seed = int(rng.integers(0, 2**31 - 1))
        setup = self._setup
        if self._exp.perturb:  # the plant's seeded perturbations follow the seed
            setup = prepare(self._exp.with_(seed=plant_seed), self._reference, build=False)
        config = replace(setup.config, seed=plant_seed, offset_m=offset, noise=0.0,
                         fixed_duration=False)
        self._obs_rng = np.random.default_rng(plant_seed)
        self._agent = _Agent()
        self._runner = Runner(self.traj, {AGENT: self._agent}, setup.plant_factory, config)
        self._setup_now = setup
        # The environment's own numerics on one thread, as in a run (mpc.threads): the agent's
        # code runs between the calls, with its own threads.
        with one_thread(fresh=True):
            self._runner.start()
            self._k, self._n = 0, self._runner.periods()
            self._t0 = time.perf_counter()
            state = self._runner.states[AGENT]
            obs, _ = self._observe(state)
        return obs, self._info(state, clipped=False)

    def step(self, action):
        if self._runner is None:
            raise RuntimeError("call reset() before step()")
        run = self._runner.runs[AGENT]
        if run.status is not RunStatus.RUNNING:
            raise RuntimeError(f"the episode has ended ({run.status}); call reset()")
        if self._k >= self._n:  # truncated: time does not run past the duration
            raise RuntimeError("the episode was truncated at its duration; call reset()")
        u = np.asarray(action, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action {u}: not finite")
        box = np.ones(2) if self.normalize_actions else self._limits
        clipped = bool(np.any(np.abs(u) > box))
        u = np.clip(u, -box, box)
        if self.normalize_actions:
            u = u * self._limits
        self._agent.command = Command(float(u[0]), float(u[1]))
        with one_thread():
            self._runner.advance(self._k, self._n)
            self._k += 1
            state = self._runner.states[AGENT]
            obs, x_err = self._observe(state)
        e = x_err / self._s
        uu = self.params.ts * u
        cost = float(e @ (self._q * e) + uu @ (self._r * uu))
        reward = (-cost if self.reward_kind == "cost" else
                  1.0 / (1.0 + cost / self.stage_cost_box) / self.reference_periods)
        terminated = run.status is not RunStatus.RUNNING
        truncated = not terminated and self._k >= self._n
        info = self._info(state, clipped)
        info["stage_cost"] = cost
        return obs, reward, terminated, truncated, info

    def render(self) -> str | None:
        """``render_mode="html"``: the episode so far as a result folder with its replay;
        the replay's path."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='html'")
            return None
        if self._runner is None:
            raise RuntimeError("call reset() before render()")
        from testbed.figures.replay import load_run, write_html
        from testbed.output.atomic import write_json
        from testbed.results import write_logs, write_reference

        if self._render_dir is None:
            self._render_dir = tempfile.mkdtemp(prefix="sav-gym-")
        out = Path(self._render_dir)
        out.mkdir(parents=True, exist_ok=True)
        runs = self._runner.runs
        write_json(out / "summary.json",
                   self._setup_now.summary(runs, time.perf_counter() - self._t0))
        write_reference(out, self.traj)
        problems = write_logs(out, runs)
        if problems:
            raise OSError("; ".join(problems))
        return str(write_html(out / "replay.html", load_run(out)))

    # ------------------------------------------------------------------ pieces
    def _observe(self, state) -> tuple[np.ndarray, np.ndarray]:
        """The observation, and the true state's error x - x_ref for the reward."""
        run = self._runner.runs[AGENT]
        seen = (add_noise(state, self._noise, self._obs_rng) if self._noise > 0 else state)
        obs = np.zeros(self.observation_space.shape)
        x_err = np.zeros(4)
        try:
            # The runner's own tracker: its next period projects this same pose (cached).
            fp = run.tracker.track(state.x_m, state.y_m, state.psi_rad)
            # The noisy pose's own point, searched near the true one's.
            fs = (fp if seen is state else
                  self.traj.project(seen.x_m, seen.y_m, seen.psi_rad, s_hint=fp.s_m))
        except FrenetError:  # no projection: the runner ends the episode at its next period
            obs[2], obs[4], obs[5] = seen.v_mps, seen.delta_rad, seen.yaw_rate_radps
            return obs, x_err
        v_r, kappa, _ = self.traj.speed_curvature(fp.s_m)
        x_err[:] = (fp.e_y_m, fp.e_psi_rad, state.v_mps - v_r,
                    state.delta_rad - self.params.wheelbase_m * kappa)
        _s, v_h, k_h = path_horizon(self.traj, fs.s_m, self.preview - 1, self.params.ts)
        vr_seen = float(v_h[0])
        obs[:6] = (fs.e_y_m, fs.e_psi_rad, seen.v_mps, seen.v_mps - vr_seen, seen.delta_rad,
                   seen.yaw_rate_radps)
        obs[6:6 + self.preview] = k_h
        obs[6 + self.preview:] = v_h
        return obs, x_err

    def _info(self, state, clipped: bool) -> dict[str, Any]:
        run = self._runner.runs[AGENT]
        # k periods of ts, to the nanosecond: 73 * 0.1 is 7.300000000000001 in floats.
        return {"t_s": round(self._k * self._runner.ts, 9), "state": state,
                "status": str(run.status), "error": run.error,
                "s_m": run.rows[-1].s_m if run.rows else 0.0, "clipped": clipped}


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (done when this module is imported)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="testbed.gym_env:SAVTrackingEnv",
                     max_episode_steps=None)


register()

__all__ = ["ENV_ID", "SAVTrackingEnv", "register"]
