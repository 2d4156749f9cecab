"""The replay page: what it embeds, that building it needs no socket, that the live viewer
listens on loopback only, and what a user sees in it in a real browser (headless Chromium)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from testbed.figures.replay import CAR_COLOURS, load_run, render_html, write_html
from testbed.figures.screenshot import (
    INSTALL_HINT,
    colour_pixels,
    dark_pixels,
    find_browser,
    rendered_dom,
    screenshot,
)
from tests.conftest import HANG_GUARD_S, run_cli, run_folder

ALLOWED_URL = re.compile(r"^http://www\.w3\.org/")  # XML namespace names: never fetched
NAMES = ("lpv", "nmpc-rti")


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    return run_folder(tmp_path_factory, "--scenario", "lane-change", "--duration", "6",
                      "--controllers", ",".join(NAMES), "--no-plots")


@pytest.fixture(scope="module")
def lost_dir(result_dir, tmp_path_factory):
    """The same run with its second car declared lost at its last step (as the runner
    writes it), to check the marker and the reason."""
    out = tmp_path_factory.mktemp("lost")
    for f in result_dir.iterdir():
        if f.is_file():
            (out / f.name).write_bytes(f.read_bytes())
    s = json.loads((out / "summary.json").read_text())
    s["controllers"][NAMES[1]].update(status="lost", error="t = 5.9 s: e_y 0.6 m beyond 0.5 m")
    (out / "summary.json").write_text(json.dumps(s))
    write_html(out / "replay.html", load_run(out))
    return out


def _payload(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="replay-data">(.*?)</script>', html, re.S)
    assert m, "no embedded replay data"
    return json.loads(m.group(1))


def test_page_embeds_the_run_and_names_it(result_dir):
    html = (result_dir / "replay.html").read_text()
    title = re.search(r"<title>(.*?)</title>", html).group(1)
    assert "lane-change" in title and all(n in title for n in NAMES)
    d = _payload(html)
    assert [c["name"] for c in d["cars"]] == list(NAMES)
    assert [c["colour"] for c in d["cars"]] == CAR_COLOURS[:2]  # the figures' colours
    s = json.loads((result_dir / "summary.json").read_text())
    for c in d["cars"]:
        assert c["description"] == s["controllers"][c["name"]]["description"]
        assert len(c["t"]) == s["controllers"][c["name"]]["steps"] == 60
        assert c["event"] is None  # completed: no marker
    assert "sav plant" in d["subtitle"] and "parameters tuned" in d["subtitle"]
    assert d["bounds"] == s["bounds"]
    assert d["bounds"]["lost_e_y_m"] == 0.5 and d["bounds"]["soft_e_y_m"] == 0.1
    # Overlapping cars are told apart: each drawn higher than the one before.
    assert [c["z_offset_m"] for c in d["cars"]] == sorted({c["z_offset_m"] for c in d["cars"]})


def test_page_is_standalone(result_dir):
    html = (result_dir / "replay.html").read_text()
    # The viewer's JavaScript (three.js and meshcat, 0.85 MB in meshcat 0.3.2) is inlined.
    assert len(html.encode()) > 800_000 and "MeshCat" in html
    for pat in (r"src\s*=\s*[\"']https?:", r"href\s*=\s*[\"']https?:", r"url\(\s*[\"']?https?:",
                r"import\s*\(?\s*[\"']https?:", r"fetch\(\s*[\"']https?:"):
        assert not re.search(pat, html), pat
    urls = set(re.findall(r"https?://[^\s\"'<>)\\]+", html))
    assert all(ALLOWED_URL.match(u) for u in urls), urls


def test_lost_car_gets_a_marker_with_its_reason(lost_dir):
    d = _payload((lost_dir / "replay.html").read_text())
    car = d["cars"][1]
    assert car["status"] == "lost" and "beyond 0.5 m" in car["error"]
    # The marker is at the last logged pose (the payload's positions are rounded to 0.1 mm).
    assert car["event"]["t_s"] == car["t"][-1]
    assert car["event"]["x_m"] == pytest.approx(car["x"][-1], abs=1e-4)
    assert car["event"]["y_m"] == pytest.approx(car["y"][-1], abs=1e-4)


def test_building_the_page_opens_no_socket(result_dir, monkeypatch, tmp_path):
    """The standalone file needs no server (meshcat's server used to listen on 0.0.0.0:7000
    while it built the page)."""
    def refuse(*args, **kwargs):
        raise AssertionError("a socket was opened while building the replay")

    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(socket, "create_server", refuse)
    monkeypatch.setattr(subprocess, "Popen", refuse)
    out = write_html(tmp_path / "r.html", load_run(result_dir))
    assert out.stat().st_size > 800_000


def test_replay_html_command(result_dir, capsys, tmp_path):
    out = tmp_path / "again.html"
    code, text, _ = run_cli(capsys, "replay", str(result_dir), "--html", str(out))
    assert code == 0 and "wrote" in text
    assert _payload(out.read_text()) == _payload((result_dir / "replay.html").read_text())


def _family(pid: int) -> list[int]:
    """The process and all its descendants (a server may run in a child process)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            todo += [int(c) for c in task.read_text().split()]
    return out


def _listening(pid: int) -> list[str]:
    """The addresses the process and its children listen on, read from /proc (not from any
    config value)."""
    inodes = set()
    for p in _family(pid):
        for fd in Path(f"/proc/{p}/fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    found = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            addr, port = f[1].split(":")
            raw = bytes.fromhex(addr)
            if v6:
                # /proc prints each 32-bit word in host order
                words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
                host = socket.inet_ntop(socket.AF_INET6, b"".join(words))
            else:
                host = socket.inet_ntop(socket.AF_INET, raw[::-1])
            found.append(f"{host}:{int(port, 16)}")
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_live_viewer_listens_on_loopback_only(result_dir):
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "replay", str(result_dir), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # blocks until the server is up and prints its URL
        m = re.search(r"at (http://[^ ]+/) ", line)
        assert m, line + proc.stderr.read()
        url = m.group(1)
        listening = _listening(proc.pid)
        assert listening, "the viewer listens nowhere"
        assert all(a.startswith("127.0.0.1:") for a in listening), listening
        assert url.startswith("http://127.0.0.1:")
        page = urllib.request.urlopen(url, timeout=HANG_GUARD_S).read().decode()
        assert "<title>lane-change" in page and "replay-data" in page
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(url + "etc/passwd", timeout=HANG_GUARD_S)
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=HANG_GUARD_S)
    assert code == 0


# --------------------------------------------------------------------------- in a browser
BROWSER = find_browser()
needs_browser = pytest.mark.skipif(BROWSER is None, reason=INSTALL_HINT)
# At the chase distance a car covers about 3000 pixels of a 1280 x 800 frame, and the first
# car shows as a rim around the second: 150 pixels of its hue near the frame's centre is a
# car that can be seen, not a stray pixel.
MIN_CAR_PIXELS = 150


@needs_browser
@pytest.mark.parametrize("time_s", [0.0, 3.0])
def test_browser_shows_each_car_at_the_centre(result_dir, time_s):
    shots = result_dir / "screenshots"
    png = screenshot(result_dir / "replay.html", shots / f"chase-t{time_s:g}.png", time_s)
    counts = {n: colour_pixels(png, c) for n, c in zip(NAMES, CAR_COLOURS, strict=False)}
    assert all(v >= MIN_CAR_PIXELS for v in counts.values()), (counts, png)


@needs_browser
def test_browser_overview_shows_the_whole_track(result_dir):
    png = screenshot(result_dir / "replay.html", result_dir / "screenshots" / "overview.png",
                     3.0, view="overview")
    # From above the track fills the free area below the info panel and above the control
    # bar: there, the reference is a near-black line 2 pixels wide along the 19 m lane change
    # (about 1000 pixels; 200 leaves room for a shorter track), and each car a disc of its
    # colour (a disc of 5 pixels' radius covers about 80).
    below_panel = (0.0, 0.45, 1.0, 0.9)
    assert dark_pixels(png, below_panel) > 200
    for n, c in zip(NAMES, CAR_COLOURS, strict=False):
        assert colour_pixels(png, c, below_panel) > 20, n


@needs_browser
def test_browser_readout_follows_the_time(lost_dir):
    dom = rendered_dom(lost_dir / "replay.html", 5.0)
    assert "<title>lane-change" in dom
    assert "t = 5.0 s of" in dom, "the clock does not show the requested time"
    for n in NAMES:
        assert f"</span>{n}</td>" in dom, n
    assert f"{NAMES[1]}: lost at t = " in dom and "beyond 0.5 m" in dom


def test_missing_meshcat_bundle_is_a_clear_error(result_dir, monkeypatch):
    import importlib.util

    from testbed.figures import replay

    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(replay.ReplayError, match="meshcat"):
        render_html(load_run(result_dir))


@needs_browser
def test_no_string_from_outside_is_parsed_as_html(result_dir, tmp_path):
    """Issue 33: the readout was built with innerHTML from the cars' names and descriptions,
    so a plug-in's description or a hand-edited summary.json ran in a colleague's browser.
    Every string is now text: a <script> description and an <img onerror> name show as
    written, and no element of theirs exists in the page."""
    out = tmp_path / "hostile"
    out.mkdir()
    for f in result_dir.iterdir():
        if f.is_file():
            (out / f.name).write_bytes(f.read_bytes())
    s = json.loads((out / "summary.json").read_text())
    s["controllers"][NAMES[0]]["description"] = '<script>document.title="pwned"</script>"q'
    s["scenario"] = '<img src=x onerror="document.title=\'pwned\'">'
    (out / "summary.json").write_text(json.dumps(s))
    write_html(out / "replay.html", load_run(out))
    dom = rendered_dom(out / "replay.html", 1.0)
    # The embedded data (an inert application/json script) holds the strings as written.
    page = re.sub(r'<script type="application/json" id="replay-data">.*?</script>', "", dom,
                  flags=re.S)
    assert "pwned</title>" not in page and "<title>pwned" not in page
    assert "&lt;script&gt;document.title" in page  # the description, shown as text
    assert "<script>document.title" not in page and "<img" not in page
