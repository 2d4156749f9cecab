"""What a result depends on is pinned, and checked (testbed.output.provenance, constraints.txt).

The published numbers (BENCHMARKS.md, the README's tables, the regression baselines) name the
versions they were made with, and those are the pinned set's; pyproject.toml's lower bounds are
the pinned versions (the only older set CI tests); a result folder made with other versions
says so when repeated.
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from testbed.output import provenance
from tests.conftest import run_cli, run_folder

REPO = Path(__file__).resolve().parents[1]
PINS = provenance.pinned()


def _requirements() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        reqs += extra
    return [Requirement(r) for r in reqs]


def test_every_dependency_is_pinned_and_its_lower_bound_is_the_pin():
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in PINS, f"{req.name} is not in constraints.txt"
        assert req.specifier.contains(PINS[name]), f"{req}: the pin {PINS[name]} is outside it"
        lower = [s.version for s in req.specifier if s.operator == ">="]
        assert lower == [PINS[name]], (
            f"{req}: its lower bound must be the pinned, tested version {PINS[name]}")


def test_the_recorded_packages_are_pinned():
    for name in provenance.PACKAGES:
        assert canonicalize_name(name) in PINS, name


def _made_by_lines() -> list[tuple[str, str]]:
    docs = [REPO / "README.md", REPO / "BENCHMARKS.md", *sorted((REPO / "docs").glob("*.md"))]
    return [(d.name, line) for d in docs for line in d.read_text().splitlines()
            if "Made by" in line or "made on" in line]


def test_published_numbers_name_the_pinned_versions():
    """Each document's "Made by ... on CPU, Python, numpy 2.4.6, ..." line names the pinned
    versions of the packages it names; the regression baselines record them too."""
    named = 0
    for doc, line in _made_by_lines():
        for name in provenance.PACKAGES:
            for version in re.findall(rf"\b{name} (\d[\w.+]*\w)", line):
                named += 1
                assert version == PINS[canonicalize_name(name)], (
                    f"{doc}: {name} {version}, but constraints.txt pins "
                    f"{PINS[canonicalize_name(name)]}: {line[:120]}")
    assert named
    # BENCHMARKS.md's head and the README's measured tables name the machine and every version.
    from testbed.output.docblocks import blocks

    head = (REPO / "BENCHMARKS.md").read_text().split("\n\n")[1]
    readme = {b.split(" -->", 1)[0].split(": ")[1]: b for b in blocks(
        (REPO / "README.md").read_text())}
    for where, text in [("BENCHMARKS.md", head),
                        *((f"README.md {o}", readme[o]) for o in (
                            "scripts/paper_figures.py", "scripts/robustness_sweep.py",
                            "scripts/make_baselines.py"))]:
        for name in provenance.PACKAGES:
            assert re.search(rf"\b{name} \d", text), f"{where} does not name {name}'s version"
        assert "cores), Python 3" in text, f"{where} does not name the machine"
    base = json.loads((REPO / "tests" / "baselines" / "tracking.json").read_text())
    for name, version in base["environment"]["packages"].items():
        assert version == PINS[canonicalize_name(name)], f"tracking.json: {name} {version}"


def test_version_changes_names_what_differs():
    now = provenance.versions()
    same = {"python": platform.python_version(), "packages": dict(now)}
    assert provenance.version_changes(same) == []
    other = {"python": "3.0.1", "packages": {**now, "mujoco": "0.0.1", "unknown-pkg": "1"}}
    assert provenance.version_changes(other) == [
        f"Python 3.0.1 -> {platform.python_version()}", f"mujoco 0.0.1 -> {now['mujoco']}"]
    # A hand-edited environment is not compared, never a traceback.
    for junk in (None, [], "x", {"packages": [1]}, {"python": 3, "packages": {"numpy": 2}}):
        assert provenance.version_changes(junk) == []


def test_pinned_reads_a_constraints_file_and_names_a_bad_line(tmp_path):
    f = tmp_path / "c.txt"
    f.write_text("# a comment\nNumPy==2.4.6  # trailing\n\nmujoco_core==4.1.0\n")
    assert provenance.pinned(f) == {"numpy": "2.4.6", "mujoco-core": "4.1.0"}
    f.write_text("numpy==2.4.6\nscipy>=1.0\n")
    with pytest.raises(ValueError, match=r"c\.txt:2: not a 'name==version' pin"):
        provenance.pinned(f)


def test_require_pinned_refuses_other_versions_in_one_line(tmp_path, capsys):
    now = provenance.versions()
    ok = tmp_path / "ok.txt"
    ok.write_text("".join(f"{k}=={v}\n" for k, v in now.items() if v))
    provenance.require_pinned("x --write", ok)  # this environment's own versions pass
    wrong = tmp_path / "wrong.txt"
    wrong.write_text(ok.read_text() + "numpy==0.0.1\n")
    with pytest.raises(SystemExit) as info:
        provenance.require_pinned("x --write", wrong)
    err = capsys.readouterr().err
    assert info.value.code == 2 and len(err.strip().splitlines()) == 1
    assert f"numpy {now['numpy']} (pinned 0.0.1)" in err and "-c constraints.txt" in err
    with pytest.raises(SystemExit):
        provenance.require_pinned("x --write", tmp_path / "missing.txt")


def test_a_script_refuses_to_write_with_other_versions(tmp_path, monkeypatch, capsys):
    """Every script's --write checks before any work (here: one whose work is long)."""
    import importlib.util

    wrong = tmp_path / "wrong.txt"
    wrong.write_text("numpy==0.0.1\n")
    monkeypatch.setattr(provenance, "CONSTRAINTS", wrong)
    monkeypatch.setattr(provenance.require_pinned, "__defaults__", (wrong,))
    spec = importlib.util.spec_from_file_location("mb", REPO / "scripts" / "make_baselines.py")
    mb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mb)
    monkeypatch.setattr(mb, "make_baselines", lambda: pytest.fail("ran before the check"))
    with pytest.raises(SystemExit) as info:
        mb.main(["--write"])
    assert info.value.code == 2 and "pinned 0.0.1" in capsys.readouterr().err
    for script in sorted((REPO / "scripts").glob("*.py")):
        text = script.read_text()
        if re.search(r'add_argument\("--write"|output_options\(', text):
            assert f'require_pinned("scripts/{script.name} --write")' in text, script.name


def test_from_warns_when_the_folder_was_made_with_other_versions(tmp_path_factory, tmp_path,
                                                                 capsys, monkeypatch):
    out = run_folder(tmp_path_factory, "--scenario", "lane-change", "--duration", "1",
                     "--controllers", "stanley", "--plant", "ideal", "--no-plots",
                     "--no-replay")
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    code, _, err = run_cli(capsys, "run", "--from", str(out), "--out", str(tmp_path / "a"),
                           "--no-plots", "--no-replay")
    assert code == 0 and "other versions" not in err
    edited = tmp_path / "edited"
    shutil.copytree(out, edited)
    s = json.loads((edited / "summary.json").read_text())
    s["environment"]["packages"]["mujoco"] = "0.0.1"
    (edited / "summary.json").write_text(json.dumps(s))
    code, _, err = run_cli(capsys, "run", "--from", str(edited), "--out", str(tmp_path / "b"),
                           "--no-plots", "--no-replay")
    assert code == 0, err
    assert f"made with other versions (mujoco 0.0.1 -> {provenance.versions()['mujoco']})" in err
