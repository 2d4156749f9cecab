"""The operating envelope and its terminal certificates (issue 12).

One certificate per parameter set covers every reference the feasibility check admits; it is
shipped, verified whenever it is read, and never trusted on its own word.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from mpc.envelope import envelope_for
from mpc.lpv.prediction import prediction_model
from mpc.lpv.terminal import (
    MARGIN,
    CertificateError,
    TerminalIngredients,
    certificate_key,
    verify,
)
from mpc.params import PRESETS, TABLE1, TUNED
from mpc.reference.feasibility import DEFAULT_ENVELOPE, check_feasibility
from mpc.reference.trajectory import Trajectory
from testbed.terminal_cache import load_certificate, read_certificate, shipped_path
from tests.conftest import run_cli


@pytest.fixture(scope="module")
def certificates():
    return {n: load_certificate(p, warn=None) for n, p in PRESETS.items()}


def test_every_preset_has_the_feasibility_checks_envelope():
    for p in PRESETS.values():
        assert envelope_for(p) == DEFAULT_ENVELOPE


def test_envelope_follows_from_the_limits_and_the_paper_bounds():
    e = DEFAULT_ENVELOPE
    # Eq. 24: L kappa + e_max,delta within the 0.7 rad steering limit.
    assert e.kappa_max_1pm == pytest.approx((0.7 - 0.1) / 0.174)
    # 85 % headroom of the car's 1 m/s^2 and 3 rad/s.
    assert (e.a_max_mps2, e.w_max_radps) == pytest.approx((0.85, 2.55))
    # The terminal law's room u~ = u_max - T_s (a_max, w_max) and the Delta-u room agree:
    # du_max - T_s (da, dw) = 2 u~.
    room = e.input_room(TUNED)
    np.testing.assert_allclose(room, [0.1 - 0.085, 0.3 - 0.255], atol=1e-12)
    np.testing.assert_allclose(np.asarray(TUNED.du_max) - e.ts * np.array(
        [e.da_max_mps2, e.dw_max_radps]), 2 * room, atol=1e-12)


def test_shipped_certificates_are_current_and_pass(certificates):
    """`python scripts/make_certificates.py --write` regenerates them after a change."""
    for name, (ing, source) in certificates.items():
        assert source == "shipped", f"{name}: the shipped certificate is stale or fails"
        c = ing.checks
        # Held to the true bounds; the synthesis's margin leaves room above rounding.
        assert c["passed"] and c["max_decrease_eig"] < 0.0
        assert c["max_input_ratio"] <= 1.0 - 0.5 * MARGIN["bounds"]
        assert c["max_state_ratio"] <= 1.0 - 0.5 * MARGIN["bounds"]
        assert ing.box == envelope_for(ing.params).parameter_box()


def test_certificate_states_its_conventions(certificates):
    d = json.loads(shipped_path(TUNED).read_text())
    assert d["input_units"] == "per_period" and d["discretisation"] == "zoh"
    for k in ("Ac1", "Ac2", "Bc", "rho_min", "rho_max", "drho_max", "envelope", "Y", "W", "G"):
        assert k in d, k
    # The model in the file is the one the MPC predicts with: rebuild A, B from it.
    T = d["control_period_s"]
    rho = (1.3, -0.7)
    ac = rho[0] * np.array(d["Ac1"]) + rho[1] * np.array(d["Ac2"])
    a = np.eye(4) + T * ac + T**2 / 2 * ac @ ac
    b = (np.eye(4) + T / 2 * ac + T**2 / 6 * ac @ ac) @ np.array(d["Bc"])
    a_ref, b_ref = prediction_model(TUNED, *rho)
    np.testing.assert_allclose(a, a_ref, atol=1e-12)
    np.testing.assert_allclose(b, b_ref, atol=1e-12)
    e = json.loads(shipped_path(TABLE1).read_text())
    assert e["discretisation"] == "euler" and {"A0", "A1", "A2", "B"} <= set(e)


def test_the_decrease_condition_holds_off_the_synthesis_grid(certificates):
    """The ZOH model is not affine in rho, so the LMIs are imposed on a grid: a check on a grid
    three times finer still passes, by the synthesis's margin."""
    ing, _ = certificates["tuned"]
    c = verify(ing, grid=51)
    assert c["passed"], c["failed"]


@pytest.mark.parametrize("damage, why", [
    (lambda d: d.update(Y=[(-np.array(y)).tolist() for y in d["Y"]]), "fails the check"),
    (lambda d: d.update(W=[(100 * np.array(w)).tolist() for w in d["W"]]), "fails the check"),
    (lambda d: d.update(Y=d["Y"][:2]), "shape"),
    (lambda d: d.update(gamma="big"), "number"),
    (lambda d: d.update(key="0" * 16), "stale"),
    (lambda d: d.pop("G"), "missing"),
])
def test_a_damaged_certificate_is_refused_and_recomputed(tmp_path, monkeypatch, damage, why):
    d = json.loads(shipped_path(TABLE1).read_text())
    damage(d)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    env = envelope_for(TABLE1)
    key = certificate_key(TABLE1, env.parameter_box(), env.input_room(TABLE1))
    with pytest.raises(CertificateError, match=why):
        read_certificate(bad, TABLE1, key)
    # And through the loader: a damaged cache entry is reported and replaced.
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr("testbed.terminal_cache.shipped_path", lambda p: tmp_path / "none.json")
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / f"terminal-{key}.json").write_text(json.dumps(d))
    notes = []
    ing, source = load_certificate(TABLE1, warn=notes.append)
    assert source == "computed" and ing.checks["passed"]
    assert len(notes) == 1 and "recomputing" in notes[0]
    assert read_certificate(tmp_path / "cache" / f"terminal-{key}.json", TABLE1, key)


def test_a_certificates_own_verdict_is_never_trusted(tmp_path):
    """Its numbers are checked again: a failing file that says "passed" is refused, and a good
    one with a damaged verdict is used with the verdict recomputed."""
    env = envelope_for(TABLE1)
    key = certificate_key(TABLE1, env.parameter_box(), env.input_room(TABLE1))
    d = json.loads(shipped_path(TABLE1).read_text())
    d["checks"] = []
    (tmp_path / "a.json").write_text(json.dumps(d))
    assert read_certificate(tmp_path / "a.json", TABLE1, key).checks["passed"]
    d["Y"] = [(3.0 * np.array(d["Y"][0])).tolist(), *d["Y"][1:]]
    d["checks"] = {"passed": True}
    (tmp_path / "b.json").write_text(json.dumps(d))
    with pytest.raises(CertificateError, match="fails the check"):
        read_certificate(tmp_path / "b.json", TABLE1, key)


def test_certify_checks_what_run_uses(capsys):
    """Issue 12: certify was hard-wired to Table 1 while run used the tuned set."""
    code, out, err = run_cli(capsys, "certify")
    assert code == 0, err
    assert "certificate   tuned (shipped" in out and "zoh" in out and "verdict       passed" in out
    assert "envelope      v 0.5-2 m/s" in out
    code, out, _ = run_cli(capsys, "certify", "--params", "table1", "--scenario", "gipsa-track")
    assert code == 0 and "certificate   table1" in out
    assert "reference     gipsa-track within the envelope: yes" in out


def test_certify_writes_the_contract_json(capsys, tmp_path):
    out = tmp_path / "terminal.json"
    code, _, err = run_cli(capsys, "certify", "--out", str(out))
    assert code == 0, err
    back = TerminalIngredients.from_dict(json.loads(out.read_text()), TUNED)
    assert verify(back)["passed"]
    code, _, err = run_cli(capsys, "certify", "--out", str(out))
    assert code == 2 and "--overwrite" in err


def test_a_reference_outside_the_envelope_is_refused_before_any_run(capsys, tmp_path):
    """A speed change at constant acceleration within the limit (as a forward-backward pass
    makes it) but whose acceleration jumps from 0 to 0.7 m/s^2: more than the terminal law
    leaves room for per period. `trajectory` called it feasible and `run` crashed with a
    TerminalSynthesisError traceback; now both refuse it, naming s."""
    def speed(s):
        return np.sqrt(0.6**2 + 2 * 0.7 * np.clip(s - 4.0, 0.0, (1.6**2 - 0.6**2) / 1.4))

    t = Trajectory.from_curvature(np.zeros_like, np.zeros_like, 12.0, speed)
    rep = check_feasibility(t)
    assert [v.quantity for v in rep.violations] == ["acceleration change"]
    f = tmp_path / "jerky.csv"
    keep = slice(None, None, 20)
    f.write_text("x_m,y_m,v_mps\n" + "".join(
        f"{a:.6f},{b:.6f},{c:.6f}\n" for a, b, c in zip(t.x[keep], t.y[keep], t.v[keep],
                                                          strict=True)))
    code, _, err = run_cli(capsys, "trajectory", str(f))
    assert code == 2 and "acceleration change" in err and "at s = " in err
    code, _, err = run_cli(capsys, "run", "--trajectory", str(f), "--out", str(tmp_path / "o"))
    assert code == 2 and "acceleration change" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("damage", ["none", "Y scaled", "Y not PD somewhere", "W x100"])
@pytest.mark.parametrize("name", ["table1", "tuned"])
def test_the_batched_check_is_the_one_point_at_a_time_check(certificates, name, damage):
    """mpc.lpv.terminal.verify (batched numpy) against its oracle (tests/oracles/terminal.py, one
    rho and one pair at a time), on both shipped certificates, whole and damaged: the same
    verdict, the same failure messages (their numbers aside), every reported number to 1e-12
    relative (LAPACK the same per matrix; only the products' summation order differs)."""
    from tests.oracles.terminal import verify_loop

    ing, _ = certificates[name]
    Y = [np.array(y) for y in ing.Y]
    W = [np.array(w) for w in ing.W]
    if damage == "Y scaled":
        Y[0] = 3.0 * Y[0]
    elif damage == "Y not PD somewhere":
        Y[1] = Y[1] - 2.0 * np.eye(4) * np.min(np.linalg.eigvalsh(Y[0]))
    elif damage == "W x100":
        W = [100.0 * w for w in W]
    bad = replace(ing, Y=tuple(Y), W=tuple(W))
    a, b = verify(bad, grid=9), verify_loop(bad, grid=9)
    assert a["passed"] == b["passed"] == (damage == "none")
    import re

    def kinds(failed: str) -> set[str]:  # the messages without their numbers
        return {re.sub(r"-?\d[\d.e+-]*", "#", m) for m in failed.split("; ")}

    assert kinds(a["failed"]) == kinds(b["failed"])
    for key, va in a.items():
        if key == "failed":
            continue  # compared above
        if key in ("passed", "du_within_limits"):
            assert va == b[key], key
        else:
            np.testing.assert_allclose(va, b[key], rtol=1e-12, err_msg=key)
