"""Regenerate the terminal certificates shipped with the package (testbed/data/certificates/).

    python scripts/make_certificates.py            (check the shipped ones; write nothing)
    python scripts/make_certificates.py --write    (solve the LMIs again and write them, and
                                                    docs/lpv_mpc.md's `testbed certify` block)

One certificate per parameter preset (`table1`, `tuned`), for its whole operating envelope
(mpc.envelope). `testbed` loads them, verifies them again and uses them; a stale one (whose key no
longer matches the parameters, the envelope or the synthesis) is passed over with a warning, and
tests/test_certificates.py fails until this script is run with --write.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from mpc.envelope import envelope_for
from mpc.lpv.terminal import CertificateError, certificate_key, synthesize
from mpc.params import PRESETS
from testbed.output.docblocks import replace_block
from testbed.terminal_cache import read_certificate, shipped_path, write_certificate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true",
                    help="solve the LMIs again and overwrite the shipped certificates")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        from testbed.output.provenance import require_pinned

        require_pinned("scripts/make_certificates.py --write")
    stale = 0
    for name, params in PRESETS.items():
        env = envelope_for(params)
        box, room = env.parameter_box(), env.input_room(params)
        path = shipped_path(params)
        if args.write:
            t0 = time.perf_counter()
            ing = synthesize(params, box=box, u_tilde_max=room, envelope=env)
            write_certificate(path, ing)
            what = f"written in {time.perf_counter() - t0:.1f} s"
        else:
            try:
                ing = read_certificate(path, params, certificate_key(params, box, room))
                what = "current"
            except CertificateError as exc:
                print(f"{name}: {path}: {exc}")
                stale += 1
                continue
        c = ing.checks
        half = np.sqrt(np.diag(ing.Y_at(box.centre))) * np.asarray(params.scaling)
        print(f"{name}: {what}; {env.describe()}")
        print(f"  rho box v [{box.rho_min[0]:g}, {box.rho_max[0]:g}] m/s, rho2 "
              f"+-{box.rho_max[1]:.3f} 1/m, per period ({box.drho_max[0]:.3f}, "
              f"{box.drho_max[1]:.3f}); u~max "
              f"({room[0]:.4f}, {room[1]:.4f})")
        print(f"  set half-widths at the centre: e_y {half[0]:.4f} m, e_psi {half[1]:.4f} rad, v "
              f"{half[2]:.4f} m/s, delta {half[3]:.4f} rad; decrease {c['max_decrease_eig']:.2e}, "
              f"input use {c['max_input_ratio']:.4f}, state use {c['max_state_ratio']:.4f}, cond P "
              f"up to {c['max_cond_P']:.3g}")
    doc = Path(__file__).resolve().parents[1] / "docs" / "lpv_mpc.md"
    if args.write:
        replace_block(doc, OWNER, certify_block(), append=False)
        print(f"written {doc}'s `testbed certify` block")
    elif certify_block() not in doc.read_text(encoding="utf-8"):
        print(f"{doc}: its `testbed certify` block is not what the command prints (--write)")
        stale += 1
    return 1 if stale else 0


OWNER = "scripts/make_certificates.py"


def certify_block() -> str:
    """What `testbed certify` prints, as docs/lpv_mpc.md shows it (a fenced block)."""
    import contextlib
    import io

    from testbed.cli.commands import main as cli

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli(["certify"])
    if code != 0:
        raise SystemExit(f"testbed certify exited {code}:\n{out.getvalue()}")
    return f"```\n$ testbed certify\n{out.getvalue().rstrip()}\n```"


if __name__ == "__main__":
    raise SystemExit(main())
