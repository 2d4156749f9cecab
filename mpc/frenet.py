"""Following a car along the reference: the Frenet tracker (eqs. 3-4, period after period).

:meth:`mpc.reference.trajectory.Trajectory.project` is a pure function of a pose and a hint. A
:class:`FrenetTracker` is what every control loop needs around it: it keeps the last arc
length as the next hint, so that each period searches near where the car was (and a path that
comes back close to itself is not mistaken for its other pass), and it knows the pose it is at,
so that a second question about the same pose in the same period is answered without a second
projection.

Who holds one:

- the runner (testbed.runner), one per controller, on the plant's true pose, for the log;
- each controller (``controller.tracker``), on the pose it is given;
- the compensator (mpc.compensation.compensator) one on the measured pose (``measured_tracker``),
  for the reference's time now, which the runner uses as its own when the controller sees the true
  pose (no measurement noise); and it *shares* its inner controller's tracker for the
  predicted pose: it projects the predicted pose first (for the understeer terms), and the
  inner controller, asked about the same pose, reads the point found.

So a compensated controller's period projects two poses, once each: the car's and the
predicted one.
"""

from __future__ import annotations

from mpc.kernels import MPC_KERNELS
from mpc.reference.trajectory import FrenetError, FrenetPoint, Trajectory

WINDOW_M = 1.0  # the hint's search window (m): Trajectory.project's default


class FrenetTracker:
    """The Frenet coordinates of one car on ``traj``, period after period (module docstring)."""

    def __init__(self, traj: Trajectory, window_m: float = WINDOW_M) -> None:
        self.traj = traj
        self.window_m = float(window_m)
        MPC_KERNELS.load()  # the projection's kernel, now rather than in the first period
        self.reset()

    def reset(self) -> None:
        """Forget where the car was: the next projection searches the whole path."""
        self._s_hint: float | None = None
        self._pose: tuple[float, float, float] | None = None
        self._point: FrenetPoint | None = None

    @property
    def s_m(self) -> float | None:
        """The last arc length found (m), the next projection's hint; None before the first."""
        return self._s_hint

    def track(self, x_m: float, y_m: float, psi_rad: float) -> FrenetPoint:
        """The Frenet point of the pose (m, m, rad), searched near the last one; the point
        already found if the pose is the one the tracker is at. Raises FrenetError where the
        pose has no projection (Assumption 2); the hint then stays where it was."""
        pose = (x_m, y_m, psi_rad)
        if pose == self._pose:
            return self._point  # type: ignore[return-value]
        self._pose = self._point = None
        fp = self.traj.project(x_m, y_m, psi_rad, self._s_hint, self.window_m)
        self._s_hint, self._pose, self._point = fp.s_m, pose, fp
        return fp


__all__ = ["FrenetError", "FrenetPoint", "FrenetTracker"]
