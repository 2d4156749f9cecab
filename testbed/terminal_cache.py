"""Terminal certificates on disk: the ones shipped with the package, and a cache for the rest.

``mpc`` does no file I/O; this is where its certificates (:mod:`mpc.lpv.terminal`) are read and
written. A parameter set's certificate covers its whole operating envelope
(:mod:`mpc.envelope`), so it is computed once, not per reference. :func:`load_certificate` looks,
in order, for:

1. the certificate shipped with the package, ``testbed/data/certificates/<params name>.json``
   (the presets; ``python scripts/make_certificates.py --write`` regenerates them);
2. ``terminal-<key>.json`` in the cache, ``$LPV_TESTBED_CACHE`` (default
   ``~/.cache/lpv-mpc-testbed``);

where the key (:func:`mpc.lpv.terminal.certificate_key`) hashes everything the synthesis depends on.
Nothing is trusted on its own word: every file is parsed with its shapes and types validated,
its key compared, and its ingredients verified again in numpy (:func:`mpc.lpv.terminal.verify`,
whatever its ``checks`` say). A file that fails any of that is reported in one line (``warn``)
and passed over; when none is usable the LMIs are solved and the result cached (written to a
temporary file and renamed into place).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from dataclasses import replace
from importlib import resources
from pathlib import Path

from mpc.envelope import envelope_for
from mpc.lpv.terminal import (
    SYNTHESIS_FIELDS,
    CertificateError,
    TerminalIngredients,
    certificate_key,
    synthesize,
    verify,
)
from mpc.params import MPCParams

MAX_CERTIFICATE_BYTES = 1_000_000  # a certificate is about 20 kB


def cache_dir() -> Path:
    return Path(os.environ.get("LPV_TESTBED_CACHE", Path.home() / ".cache" / "lpv-mpc-testbed"))


def shipped_path(params: MPCParams) -> Path:
    """Where the package keeps the certificate of a preset (it may not exist)."""
    return Path(str(resources.files("testbed") / "data" / "certificates")) / f"{params.name}.json"


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def read_certificate(path: Path, params: MPCParams, key: str) -> TerminalIngredients:
    """Read, validate and verify one certificate file; :class:`CertificateError` says why not."""
    try:
        if not path.is_file():
            raise CertificateError("not a regular file")
        with open(path, "rb") as f:
            raw = f.read(MAX_CERTIFICATE_BYTES + 1)
    except OSError as exc:
        raise CertificateError(f"cannot be read ({exc.strerror})") from None
    if len(raw) > MAX_CERTIFICATE_BYTES:
        raise CertificateError(f"larger than {MAX_CERTIFICATE_BYTES} bytes")
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise CertificateError(f"not JSON ({exc})") from None
    if not isinstance(d, dict):
        raise CertificateError("not a JSON object")
    if d.get("key") != key:
        raise CertificateError(f"stale: its key {d.get('key')!r} is not this parameter set's "
                               f"{key!r} (the parameters, envelope or synthesis changed)")
    ing = TerminalIngredients.from_dict(d, params)
    checks = verify(ing)
    if not checks["passed"]:
        raise CertificateError(f"fails the check: {checks['failed']}")
    return replace(ing, checks=checks, envelope=ing.envelope or envelope_for(params))


def load_certificate(
    params: MPCParams, warn: Callable[[str], None] | None = _stderr,
    note: Callable[[str], None] | None = None,
) -> tuple[TerminalIngredients, str]:
    """The envelope certificate of ``params`` and where it came from: "shipped", "cache" or
    "computed" (module docstring). Raises :class:`mpc.lpv.terminal.TerminalSynthesisError` only if
    the LMIs themselves cannot be met. ``note`` hears what a synthesis is doing (it takes
    15-25 s): before it starts and when it is done."""
    import time

    from mpc.params import PRESETS

    env = envelope_for(params)
    box, room = env.parameter_box(), env.input_room(params)
    key = certificate_key(params, box, room)
    cached = cache_dir() / f"terminal-{key}.json"
    # The package ships the presets' certificates; a set that differs from a preset only in
    # what the synthesis does not read (the horizon, the curvature's sampling, the input
    # change weight) has that preset's, and any other goes to the cache by key.
    same = [p for p in PRESETS.values()
            if all(getattr(p, k) == getattr(params, k) for k in SYNTHESIS_FIELDS)
            and (p == params or _key_of(p) == key)]
    shipped = shipped_path(same[0]) if same else None
    for source, path in (("shipped", shipped), ("cache", cached)):
        if path is None or not path.exists():
            continue
        try:
            return read_certificate(path, params, key), source
        except CertificateError as exc:
            if warn is not None:
                warn(f"warning: terminal certificate {path}: {exc}; "
                     f"{'trying the cache' if source == 'shipped' else 'recomputing it'}")
    if note is not None:
        note(f"certifying parameters {params.name}: solving the terminal LMIs over the "
             f"envelope {env.describe()} (cvxpy + Clarabel, 15-25 s)")
    t0, c0 = time.perf_counter(), time.process_time()
    ing = synthesize(params, box=box, u_tilde_max=room, envelope=env)
    written = write_certificate(cached, ing, warn)
    if note is not None:
        note(f"certified in {time.perf_counter() - t0:.1f} s ({time.process_time() - c0:.1f} s "
             f"CPU); key {key}" + (f", cached as {cached}" if written else ""))
    return ing, "computed"


def _key_of(params: MPCParams) -> str:
    """The certificate key of ``params`` over its own envelope."""
    env = envelope_for(params)
    return certificate_key(params, env.parameter_box(), env.input_room(params))


def write_certificate(path: Path, ing: TerminalIngredients,
                      warn: Callable[[str], None] | None = _stderr) -> bool:
    """Write ``ing`` to ``path`` atomically; a failure (read-only home, full disk) is reported
    and returns False: the cache is an optimisation, the certificate in memory stands."""
    from testbed.output.atomic import WriteError, describe, write_text

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if warn is not None:
            warn(f"warning: cannot write the terminal certificate {path} ({describe(exc)})")
        return False
    try:
        write_text(path, json.dumps(ing.to_dict(), indent=1))
        return True
    except WriteError as exc:
        if warn is not None:
            warn(f"warning: terminal certificate: {exc}")
        return False
