"""A plug-in controller in a process of its own (``--isolate-plugins``; campaigns by default).

In the run's own process a plug-in can end everything: ``os._exit(7)`` in ``step`` ended
`testbed run` with exit 7 and the other controllers' logs cut at their last flush, and a
thread it left running kept the command from exiting. Here the plug-in lives in a child
Python process (``python -P -m testbed.isolation FD PARENT_PID``, started with
:mod:`subprocess`: a Dask worker is a daemonic process, which :mod:`multiprocessing` refuses
children), and
:class:`IsolatedController` stands in for it in the run: each ``reset``, ``step``,
``model_steering_rad`` and ``estimates`` call is sent over a pipe and its return sent back.

- A child that ends (``os._exit``, a crash, the OOM killer) fails that controller with how it
  ended (:class:`PluginProcessEnded`, which testbed.controllers.CheckedController reports as
  the plug-in's breach of the interface); the others run on and the exit code stays in the
  contract. The child is a plain process, so the plug-in may start processes of its own.
- At the end of the run (:meth:`IsolatedController.close`), or when the stand-in is dropped,
  the child is told to go and ends with ``os._exit(0)``: threads it left do not hold it; one
  that does not answer within :data:`CLOSE_WAIT_S` is killed.
- A child whose parent is gone (killed, say) ends with it: at once on Linux, within
  :data:`ORPHAN_POLL_S` elsewhere.
- The child is in a session of its own and ignores SIGINT: a terminal's Ctrl-C or hang-up
  reaches the run alone, and the run, not the plug-in, decides what it stops
  (testbed.signals).
- What crosses is pickled: the plug-in gets its own reference and parameters (as in-process
  it gets deep copies), and its returns come back as values, checked by the same
  testbed.controllers.CheckedController as in-process. An exception it raises comes back as
  itself when it can be pickled, else as a RuntimeError with its type and text.
- The runner's step CPU time of an isolated plug-in is its own thread's (the round trip) plus
  the child's thread CPU time for the call (:attr:`IsolatedController.cpu_s`).
- Not carried over: the plug-in's ``tracker`` (the compensation then projects the pose with its
  own).

The cost is a pickled round trip per call (about 0.3 ms) and a child's start per run (about
0.15 s): ``scripts/isolation_cost.py`` measures both (docs/controllers.md).
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import weakref
from multiprocessing.connection import Connection
from typing import Any

CLOSE_WAIT_S = 5.0  # a child told to go that has not ended by then is killed
ORPHAN_POLL_S = 0.5  # how often the child looks whether its parent is still there
# What the stand-in carries over when the plug-in has it (docs/controllers.md).
OPTIONAL = ("model_steering_rad", "estimates")


class PluginProcessEnded(RuntimeError):
    """The plug-in's process ended (or stopped answering) in the middle of a call, or sent
    what this process cannot read: testbed.controllers.CheckedController reports it as the
    plug-in's breach of the interface."""


def short_repr(x: object) -> str:
    """``repr(x)`` cut to 60 characters, for a message (here and testbed.controllers)."""
    text = repr(x)
    return text if len(text) <= 60 else text[:57] + "..."


def _how_it_ended(code: int | None) -> str:
    if code is None:
        return "stopped answering"
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"ended with exit code {code}"


def _shutdown(process: subprocess.Popen, conn: Connection) -> None:
    """Tell the child to go, wait :data:`CLOSE_WAIT_S`, then kill it (idempotent)."""
    if process.poll() is None:
        try:
            conn.send(("close", ()))
        except (OSError, ValueError):
            pass
        try:
            process.wait(CLOSE_WAIT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    try:
        conn.close()
    except OSError:
        pass


class IsolatedController:
    """The stand-in for plug-in ``name`` built in a child process (module docstring) by
    ``factory(reference, params)``; it raises what the factory raised. The factory crosses by
    name (pickle): a module-level function or class, as testbed.controllers.plugin_factory
    resolves them."""

    def __init__(self, name: str, factory, reference: object, params: object) -> None:
        import socket

        try:
            by_name = pickle.dumps(factory)
        except Exception as exc:
            raise RuntimeError(f"cannot run in a process of its own: its factory cannot be "
                               f"sent there by name ({type(exc).__name__}: {exc})") from None
        self.name = name
        self.cpu_s = 0.0  # the CPU time (s) the calls took in the child, in total
        ours, theirs = socket.socketpair()
        # This process's import path, in its order (as the kernels' build gets it): the child
        # finds this very testbed, installed or run from a checkout, and nothing ahead of
        # the standard library that this process does not have there.
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        try:
            self.process = subprocess.Popen(
                # -P: the current folder is not put first on the child's path (unless this
                # process has it), so a folder holding a testbed/ of its own cannot stand in
                # for this module.
                [sys.executable, "-P", "-m", "testbed.isolation", str(theirs.fileno()),
                 str(os.getpid())],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, close_fds=True,
                env=env, start_new_session=True)  # a terminal's Ctrl-C reaches the run alone
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._finalizer = weakref.finalize(self, _shutdown, self.process, self._conn)
        # No time limit: a factory may take as long as in this process (a campaign's
        # --cell-timeout-s bounds a cell); a child that dies starting is an EOF, said.
        caps = self._call("build", (list(sys.path), by_name, reference, params))
        for method in OPTIONAL:
            if method in caps:
                setattr(self, method, self._method(method))
        self.kind: str = caps["kind"]  # the factory's return, as build_plugin says it
        self.missing: list[str] = caps["missing"]  # interface methods that return lacks

    def _method(self, method: str):
        def call(*args):
            return self._call(method, args)

        call.__name__ = method
        return call

    def _ended(self, during: str) -> PluginProcessEnded:
        try:
            code = self.process.wait(CLOSE_WAIT_S)
        except subprocess.TimeoutExpired:
            code = None
        self._finalizer()
        return PluginProcessEnded(f"process {_how_it_ended(code)} during {during}")

    def _call(self, method: str, args: tuple) -> Any:
        if not self._finalizer.alive:
            raise PluginProcessEnded(f"process was closed before {method}")
        try:
            self._conn.send((method, args))
            message = self._conn.recv_bytes()
        except (EOFError, OSError):
            raise self._ended(method) from None
        try:
            kind, value = pickle.loads(message)
        except Exception as exc:  # a class this process cannot import, say
            raise PluginProcessEnded(f"{method}'s return from its process could not be read: "
                                     f"{type(exc).__name__}: {exc}") from None
        if kind == "ok":
            value, cpu_s = value
            self.cpu_s += cpu_s
            return value
        if kind == "exit":
            raise SystemExit(value)
        raise value

    def reset(self, state=None) -> None:
        self._call("reset", (state,))

    def step(self, t_s, state):
        return self._call("step", (t_s, state))

    def close(self) -> None:
        """End the child now (module docstring); later calls fail that controller."""
        self._finalizer()


# ------------------------------------------------------------------ the child's side
def _picklable(exc: BaseException) -> BaseException:
    """``exc`` if it survives a pickle round trip, else a RuntimeError saying what it was."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _build(path: list[str], factory: bytes, reference: object, params: object) -> tuple:
    """The plug-in, its factory imported with the parent's import path (with the current
    folder if it had it), and what the stand-in needs to know of it."""
    sys.path[:] = path
    ctrl = pickle.loads(factory)(reference, params)
    caps = {"kind": f"{type(ctrl).__name__} {short_repr(ctrl)}",
            "missing": [m for m in ("reset", "step") if not callable(getattr(ctrl, m, None))],
            **{m: True for m in OPTIONAL if callable(getattr(ctrl, m, None))}}
    return ctrl, caps


def _answer(conn: Connection, call, args: tuple, sent=lambda value: value) -> object:
    """Send ``sent`` of what ``call(*args)`` returns with the CPU time it took here (s), or how
    it failed; the return (None if it failed)."""
    import time

    value = None
    try:
        c0 = time.thread_time()
        value = call(*args)
        reply = ("ok", (sent(value), time.thread_time() - c0))
    except SystemExit as exc:
        reply = ("exit", exc.code if isinstance(exc.code, (int, str, type(None))) else
                 repr(exc.code))
    except BaseException as exc:  # the plug-in's failure is the parent's to report
        reply = ("raise", _picklable(exc))
    try:
        conn.send(reply)
    except Exception as exc:  # its return cannot be pickled
        conn.send(("raise", RuntimeError(
            f"its return could not be sent from its process: {type(exc).__name__}: {exc}")))
    return value


def _end_with(parent: int) -> None:
    """End this process with its parent, even in the middle of a plug-in's step (a campaign's
    worker killed for a cell past its time limit would otherwise leave a plug-in that sleeps
    an hour sleeping; one killed with its sweep would go on building the plug-in, unseen).
    On Linux the kernel kills it the moment the parent's thread that started it ends
    (PR_SET_PDEATHSIG: that thread runs the whole run); elsewhere, and as a second guard, it
    ends within :data:`ORPHAN_POLL_S`."""
    import threading
    import time

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass  # the poll below still holds
    if os.getppid() != parent:  # the parent went before the guard was set
        os._exit(0)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(ORPHAN_POLL_S)
        os._exit(0)

    threading.Thread(target=watch, name="testbed-isolation-parent", daemon=True).start()


def serve(conn: Connection, parent: int) -> None:
    """Build the plug-in the first message names, then answer calls until told to close or
    the parent (pid ``parent``) goes; then end at once: threads the plug-in left must not
    hold the process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _end_with(parent)
    ctrl: Any = None
    while True:
        try:
            method, args = conn.recv()
        except (EOFError, OSError):
            os._exit(0)
        if method == "close":
            os._exit(0)
        if method == "build":
            built = _answer(conn, _build, args, sent=lambda built: built[1])
            ctrl = built[0] if built is not None else None
            continue
        _answer(conn, getattr(ctrl, method), args)


if __name__ == "__main__":
    serve(Connection(int(sys.argv[1])), int(sys.argv[2]))
