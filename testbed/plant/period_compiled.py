"""The physics steps of one control period in one compiled loop (numba).

Each physics step of the plant is MuJoCo's ``mj_step1``, the tyre forces and the low level
(servo, Ackermann, ESC) written between the two half-steps, then ``mj_step2``:
:meth:`testbed.plant.car.Plant._substep` does that one step at a time from Python through
MuJoCo's public API (where its library is not found; tests/test_plant.py holds the two to the
same bits). Here the 50
steps of a 0.1 s period run in one call: MuJoCo's two half-steps are called through their C
entry points in the ``libmujoco`` the ``mujoco`` package ships, by their addresses (found
through ctypes in this process and passed in as integers, called through
:data:`mpc.kernels.call_void2`, so the compiled code holds no address and is kept on disk),
with the model's and the data's C pointers (``MjModel._address``, ``MjData._address``).
The kernels between them are :mod:`testbed.plant.tyres_compiled` and
:mod:`testbed.plant.lowlevel_compiled`, unchanged. What this saves is the Python glue around
each physics step (about 4 of its 10.6 microseconds, MuJoCo's own being 6.3).

Where the library cannot be found (a ``mujoco`` build without it beside the package),
:func:`mujoco_steps` returns None and the plant steps from Python, as before, and says so
(``Plant.period_loop``).
"""

from __future__ import annotations

import ctypes
import glob
import os

from mpc.kernels import call_void2
from testbed.plant.kernels import PLANT_KERNELS
from testbed.plant.lowlevel_compiled import lowlevel_step
from testbed.plant.tyres_compiled import apply_tyres

_STEPS: tuple | None = None
_LIB = None  # the ctypes handle, held so that the addresses stay valid


def mujoco_steps() -> tuple | None:
    """The addresses of (mj_step1, mj_step2), functions of two pointers, or None without the
    library."""
    global _STEPS, _LIB
    if _STEPS is None:
        import mujoco

        here = os.path.dirname(mujoco.__file__)
        found = sorted(glob.glob(os.path.join(here, "libmujoco.so*"))
                       + glob.glob(os.path.join(here, "libmujoco*.dylib"))
                       + glob.glob(os.path.join(here, "mujoco.dll")))
        if not found:
            _STEPS = ()
        else:
            # (const mjModel*, mjData*): pointers, passed as 64-bit integers.
            _LIB = ctypes.CDLL(found[0])
            _STEPS = tuple(ctypes.cast(getattr(_LIB, name), ctypes.c_void_p).value
                           for name in ("mj_step1", "mj_step2"))
    return _STEPS or None


@PLANT_KERNELS.kernel(
    "none(i8, u8, u8, u8, u8, b1, f8, f8, f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], "
    "i8, i8, i8[::1], i8[::1], f8[:, ::1], f8[::1], f8[::1], f8[:, ::1], i8, i8, f8[::1], "
    "f8[::1], i8[::1], f8[::1], f8[::1], f8[::1], i8[::1], f8[::1], f8[::1], f8[::1], i8[::1])")
def run_period(n, step1, step2, m_ptr, d_ptr, sav, a_cmd, w_cmd, qv, xpos, xmat, xipos, sens,
               touch0, chassis, bodies, spins, poly, lims, patch, xfrc, spin_l, spin_r, sx, sbuf,
               sidx, sp, dx, dbuf, didx, dp, geom, ctrl, act):
    """``n`` physics steps with the command (a_cmd, w_cmd) held: Plant._substep's order."""
    for _ in range(n):
        call_void2(step1, m_ptr, d_ptr)
        if sav:
            apply_tyres(qv, xpos, xmat, xipos, sens[touch0:touch0 + 4], chassis, bodies, spins,
                        poly, lims, patch, xfrc)
        lowlevel_step(a_cmd, w_cmd, qv[spin_l], qv[spin_r], sx, sbuf, sidx, sp, dx, dbuf, didx,
                      dp, geom, ctrl, act)
        call_void2(step2, m_ptr, d_ptr)



__all__ = ["mujoco_steps", "run_period"]
