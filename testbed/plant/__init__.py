"""The car's world behind one door: the MuJoCo plant and what it is made of.

- ``car``: :class:`Plant`, the GIPSA-lab scaled car of ``mjcf/gipsa_car.xml``, its presets and
  state (the nonlinear plant every controller drives);
- ``errors``: the plant's errors (``PlantError``, ``PlantDiverged``), which its helpers raise;
- ``lowlevel``: the steering servo and the ESC's speed loop between a command and the wheels;
- ``tyres``: the identified, speed-scheduled tyre forces applied at each contact patch;
- ``tyres_compiled``: those forces for the four wheels, compiled (mpc.kernels), the hot path;
- ``lowlevel_compiled``: the servo, Ackermann and ESC step, compiled (mpc.kernels), the hot path;
- ``period_compiled``: a control period's physics steps in one compiled loop, MuJoCo's
  half-steps called through its C library;
- ``kernels``: the three compiled modules above as one library of mpc.kernels kernels;
- ``validation``: open-loop traces and the reference models (kinematic, bicycle) the plant is
  checked against;
- ``openloop``: `testbed openloop`, a command file through the plant;
- ``steady_map``: the plant's own steady turns, measured on it (the tightest turn it holds at
  each speed, and the steering that holds a curve: testbed.grip's steering share);
- ``steady_turn``: the plant's steady turn on one curvature at one speed, found on it, with
  its whole state: where a run that starts in a curve starts.

``from testbed.plant import Plant`` is the door the rest of the testbed uses.
"""

from testbed.plant.car import (
    PRESETS,
    Plant,
    PlantDiverged,
    PlantError,
    VehicleState,
    default_mjcf,
)

__all__ = ["PRESETS", "Plant", "PlantDiverged", "PlantError", "VehicleState", "default_mjcf"]
