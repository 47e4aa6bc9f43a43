"""The instructor's dashboard in a real browser (Playwright driving Debian's Chromium) on a loopback session:
ω and Δ/ε update as the station streams, "expert takeover" takes the station to expert-only within a window,
a control without the token is refused, and the page's latency stamps come back. Screenshots are kept in
``tests/artifacts/``."""

import csv
import shutil
import threading
import time
from pathlib import Path

import pytest

from live import protocol as P
from live.controls import InstructorControls, new_token
from live.dashboard import Dashboard, DashboardHub
from live.server import DecisionServer, default_filter
from live.station import run_station
from shared_control import ConstantPolicy

ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs gcc")


def browser():
    """Chromium through Playwright (the system's: .ci/run installs Debian's when missing)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="the dashboard tests need playwright (dev extra)")
    if CHROMIUM is None:
        pytest.fail("no chromium on PATH: apt-get install chromium (.ci/run does)")
    pw = sync_api.sync_playwright().start()
    return pw, pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])


def test_the_controls_are_authenticated_logged_and_bounded(tmp_path):
    token = new_token()
    c = InstructorControls(token, log=tmp_path / "controls.csv")
    assert not c.apply("wrong" * 8, "takeover").accepted and c.mode == "agent"
    assert c.apply(token, "tighten", 0.001).reason.startswith("no session yet")
    c.start(0.002)
    assert c.apply(token, "tighten", 0.0015).accepted and c.rmse_limit == 0.0015
    assert "needs confirmation" in c.apply(token, "tighten", 0.0018).reason  # loosening
    assert c.apply(token, "tighten", 0.0018, confirm=True).accepted and c.rmse_limit == 0.0018
    assert "(0, 0.002]" in c.apply(token, "tighten", 0.003, confirm=True).reason  # never past the station's
    assert c.target(0.7) == 0.7 and c.apply(token, "pause").accepted
    assert c.target(0.2) == 0.7 and c.target(0.9) == 0.7  # the authority held
    assert c.apply(token, "takeover").accepted and c.target(0.9) == 0.0
    assert "resume first" in c.apply(token, "pause").reason
    assert c.apply(token, "end").accepted and c.ended and not c.apply(token, "resume").accepted
    c.close()
    rows = list(csv.DictReader(open(tmp_path / "controls.csv")))
    assert len(rows) == 11 and [r["accepted"] for r in rows].count("1") == 5
    assert rows[0]["reason"].startswith("the control token")


def test_a_served_session_that_closed_no_window_is_reported_without_a_figure_of_nothing(tmp_path):
    import warnings

    from dualtrain.report import load_folder, write_report
    from live.server import DECISION_COLUMNS

    (tmp_path / "decisions.csv").write_text(",".join(DECISION_COLUMNS) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean of an empty series
        rec = load_folder(tmp_path)
        out = write_report([tmp_path], tmp_path.parent / "empty.html")
    assert rec.kind == "served session" and rec.numbers["windows"] == 0 and not rec.windows
    assert "<img" not in out.read_text()


def test_the_dashboard_shows_the_session_live_and_expert_takeover_reaches_the_station(tmp_path):
    ARTIFACTS.mkdir(exist_ok=True)
    key_file = P.write_key(tmp_path / "k.key")
    key = P.read_key(key_file)
    hub, controls = DashboardHub(), InstructorControls(new_token(), log=tmp_path / "controls.csv")
    dash = Dashboard(hub, controls).start()
    srv = DecisionServer(key, ConstantPolicy(0.8), make_filter=default_filter, hub=hub, controls=controls,
                         log=tmp_path / "decisions.csv")
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 60, "idle_timeout": 10}, daemon=True)
    th.start()
    host, port = srv.address
    log = tmp_path / "station.csv"
    result = {}
    station = threading.Thread(target=lambda: result.update(zip(
        ("rc", "summary", "err"), run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds",
                                               "7", "--deviation", "0.001", "--log", str(log)], timeout=60))))
    pw, chromium = browser()
    try:
        page = chromium.new_page(viewport={"width": 1280, "height": 900})
        page.goto(dash.url)
        station.start()
        page.wait_for_function("document.getElementById('delta').textContent !== '–'", timeout=20_000)
        first = (page.text_content("#omega"), page.text_content("#delta"), page.evaluate("window.dashFrames"))
        page.wait_for_function(f"window.dashFrames > {first[2] + 20}", timeout=10_000)  # ≥ 20 frames more
        page.wait_for_function(f"document.getElementById('delta').textContent !== '{first[1]}' || "
                               f"document.getElementById('omega').textContent !== '{first[0]}'", timeout=10_000)
        assert "Hz" in page.text_content("#session")
        page.screenshot(path=str(ARTIFACTS / "dashboard-live.png"), full_page=True)
        # a control without the token is refused, and says so
        page.fill("#token", "")
        page.click("#takeover")
        page.wait_for_function("document.getElementById('status').textContent.includes('refused')", timeout=5000)
        assert controls.mode == "agent"
        denied = page.request.post(dash.url.split("?")[0] + "control", data={"action": "end", "token": "x"})
        assert denied.status == 403 and controls.mode == "agent"
        page.fill("#token", dash.url.split("token=")[1])
        pressed = time.time()
        page.click("#takeover")
        page.wait_for_function("document.getElementById('mode').textContent === 'takeover'", timeout=5000)
        page.screenshot(path=str(ARTIFACTS / "dashboard-takeover.png"), full_page=True)
        latency = page.evaluate("window.dashLatency")
        # the station's BYE: the page says the session ended and keeps its last state (not a blank page)
        page.wait_for_function("document.getElementById('session').textContent.includes('session ended')",
                               timeout=20_000)
        assert page.text_content("#omega") not in ("", "–") and page.evaluate("window.dashFrames") > 20
    finally:
        station.join(60)
        chromium.close()
        pw.stop()
        th.join(15)
        srv.close()
        dash.stop()
        controls.close()
    assert result["rc"] == 0, result.get("err")
    rows = list(csv.DictReader(open(tmp_path / "decisions.csv")))
    assert rows and all(float(r["omega_target"]) > 0 for r in rows[:2])  # the agent's, before the press
    assert float(rows[-1]["omega_target"]) == 0.0  # expert takeover: every decision after it targets 0
    samples = list(csv.DictReader(open(log)))
    assert float(samples[-1]["omega"]) == 0.0  # the station went expert-only (ramped, within the contract)
    assert 1.0 <= (time.time() - pressed) and len(latency) >= 20
    assert all(0 <= x < 5000 for x in latency)  # stamped at the server, read back from the page (bench: p99)
    _the_report_of_the_session_opens_with_its_figures_and_numbers(tmp_path)


def _the_report_of_the_session_opens_with_its_figures_and_numbers(served: Path) -> None:
    from dualtrain.cli import main
    from rl.ddpg import DDPG

    agent = DDPG(3, 1).save(served.parent / "agent.safetensors")
    reg = served.parent / "regulated"
    assert main(["regulate", str(agent), "--scenario", "I-1", "--runs", "1", "--steps", "4", "--out", str(reg)]) == 0
    out = served.parent / "report.html"
    assert main(["report", str(served), str(reg), "--out", str(out)]) == 0
    assert main(["report", str(served), "--out", str(out)]) == 2  # never replaced without --force
    assert main(["report", str(served.parent / "nothing"), "--out", str(served.parent / "r2.html")]) == 2
    pw, chromium = browser()
    try:
        page = chromium.new_page(viewport={"width": 1000, "height": 1400})
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto(out.as_uri())
        images = page.eval_on_selector_all("img", "els => els.map(e => e.naturalWidth)")
        text = page.text_content("body")
        page.screenshot(path=str(ARTIFACTS / "report.png"), full_page=True)
        page.pdf(path=str(ARTIFACTS / "report.pdf"))  # printable
    finally:
        chromium.close()
        pw.stop()
    assert requests == [out.as_uri()]  # self-contained: no other request
    assert len(images) >= 4 and all(w > 100 for w in images)  # across sessions, both sessions, regulation.png
    assert "Across sessions" in text and "instructor controls" in text and "takeover" in text
    assert "mean Φ_Δ" in text and "filter interventions" in text and "regulation" in text
