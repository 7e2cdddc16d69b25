"""The dashboard in a real browser and the live Foxglove bridge, on a real twin.

Router, sim, agent, gateway (uvicorn) and ``uavris foxglove`` run as OS processes on
127.0.0.1 (free ports, multicast scouting off). The page is driven by Playwright in
Debian's headless Chromium (``/usr/bin/chromium``; ``.ci/run`` installs it); every
console error or uncaught page error fails the test. A screenshot of each view is
written under the test's tmp dir; with ``UAVRIS_UPDATE_SCREENSHOTS=1`` the top of the
run view is also copied to ``docs/img/dashboard.png`` (the README's picture).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

import httpx
import jsonschema
import pytest
from uavris_common.scene import scene_update_schema

from .test_e2e import Stack, free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CHROMIUM = Path("/usr/bin/chromium")
# Headless and quiet: without the background-networking flags Chromium keeps trying to
# reach Google services, which on a closed network is a flood of failing connections.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
SCENARIO = {"name": "dash-city", "base": "paper-default",
            "overrides": {"episode.length_slots": 12}}
README_SHOT = Path(__file__).resolve().parents[2] / "docs" / "img" / "dashboard.png"


def _need_browser():
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} missing: .ci/run installs Debian's chromium package")
        pytest.skip(f"{CHROMIUM} missing (apt-get install chromium)")
    return pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    s = Stack(tmp_path_factory.mktemp("dash"))
    s.env["UAVRIS_API_NICENESS"] = "0"
    try:
        s.start()
        r = httpx.post(f"{s.url}/scenarios", json=SCENARIO, timeout=10)
        assert r.status_code == 201, r.text
        s.fox_port = free_port()
        s.spawn("foxglove", "foxglove", "--port", str(s.fox_port), "--api", s.url,
                "--max-scene-hz", "50")
        yield s
    except BaseException:
        print(s.logs())
        raise
    finally:
        s.close()


@pytest.fixture
def browser(tmp_path):
    sync_api = _need_browser()
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=str(CHROMIUM), headless=True,
            args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 1000})
        problems: list[str] = []
        page = ctx.new_page()
        page.on("console", lambda m: m.type == "error" and problems.append(
            f"console: {m.text} ({m.location.get('url')})"))
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        page.set_default_timeout(60_000)
        try:
            yield page, problems
        finally:
            ctx.close()
    assert problems == [], "\n".join(problems)


def _points(page, key: str) -> int:
    box = page.query_selector(f"#curve-{key}")
    return int(box.get_attribute("data-points")) if box else 0


def _stop_and_release(twin, rid):
    httpx.post(f"{twin.url}/runs/{rid}/stop", timeout=30)
    wait_for(lambda: all(n["run_id"] != rid or n["state"] != "running"
                         for n in twin.health()["nodes"]), 20, "nodes released")


def test_foxglove_client_receives_the_live_scene(twin):
    from common.foxglove_ws import FoxgloveClient

    wait_for(lambda: twin.children["foxglove"].alive and "foxglove bridge on"
             in twin.children["foxglove"].tail(), 30, "bridge listening")
    client = FoxgloveClient(f"ws://127.0.0.1:{twin.fox_port}")
    rid = None
    try:
        client.wait_channels("/scene", "/rates", "/power", "/reward")
        client.subscribe("/scene")
        client.subscribe("/rates")
        rid = httpx.post(f"{twin.url}/runs", timeout=15, json={
            "scenario": "dash-city", "algorithm": "random", "episodes": 400, "seed": 5,
            "num_envs": 2}).json()["id"]
        schema = scene_update_schema()
        validator = jsonschema.validators.validator_for(
            schema, default=jsonschema.Draft202012Validator)(schema)
        seen: dict[str, int] = {}
        static = None
        deadline = time.monotonic() + 90
        for topic, _t, payload in client.messages(timeout_s=30):
            msg = json.loads(payload)
            seen[topic] = seen.get(topic, 0) + 1
            if topic == "/scene":
                assert list(validator.iter_errors(msg)) == []
                ids = [e["id"] for e in msg["entities"]]
                assert ids[-3:] == ["uav", "users", "links"]
                if "buildings" in ids:
                    static = msg
            if topic == "/rates":
                assert msg["run_id"] == rid and len(msg["rates_bps"]) == 4
            if static is not None and seen.get("/scene", 0) >= 5 and seen.get("/rates"):
                break
            assert time.monotonic() < deadline, seen
        assert static is not None, seen
        expected = httpx.get(f"{twin.url}/runs/{rid}/scene").json()["entities"]
        assert [e for e in static["entities"] if e["id"] in ("buildings", "ris")] == expected
    finally:
        client.close()
        if rid is not None:
            _stop_and_release(twin, rid)


def test_dashboard_start_watch_stop_replay(twin, browser, tmp_path):
    page, _problems = browser
    page.goto(f"{twin.url}/")
    page.wait_for_selector("#runs-table")
    page.wait_for_function("document.querySelector('#health').textContent.includes('sim-e2e')")
    page.wait_for_selector("select[name=scenario] option[value=dash-city]", state="attached")
    page.screenshot(path=str(tmp_path / "runs.png"), full_page=True)

    # Choosing a scenario previews its map (GET /scenarios/{name}/scene) before any run.
    page.select_option("select[name=scenario]", "dash-city")
    page.wait_for_function("document.querySelector('#preview-map').dataset.scenario "
                           "=== 'dash-city'")
    cubes = httpx.get(f"{twin.url}/scenarios/dash-city/scene").json()["entities"][0]["cubes"]
    assert page.get_attribute("#preview-map", "data-buildings") == str(len(cubes)) != "0"
    assert page.get_attribute("#preview-map", "data-ris") == "1"
    assert "dash-city" in page.text_content("#preview-caption")

    # Start a run from the form; the page goes to the run's view.
    page.select_option("select[name=algorithm]", "ddqn")
    page.fill("input[name=episodes]", "300")
    page.fill("input[name=seed]", "3")
    page.fill("input[name=num_envs]", "4")
    page.click("#start-form button[type=submit]")
    page.wait_for_function("location.hash.startsWith('#/runs/run-')")
    rid = page.evaluate("location.hash.split('/')[2]")
    assert httpx.get(f"{twin.url}/runs/{rid}").json()["algorithm"] == "ddqn"

    # Live: the map draws the UAV from telemetry, the curves gain points.
    page.wait_for_function("Number(document.querySelector('#map').dataset.frames || 0) >= 3")
    uav = [float(v) for v in page.get_attribute("#map", "data-uav").split(",")]
    cfg = httpx.get(f"{twin.url}/scenarios/dash-city").json()["config"]
    assert cfg["area"]["x_min_m"] <= uav[0] <= cfg["area"]["x_max_m"]
    assert cfg["area"]["y_min_m"] <= uav[1] <= cfg["area"]["y_max_m"]
    assert page.get_attribute("#rates", "data-users") == str(cfg["users"]["num_users"])
    page.wait_for_function("Number(document.querySelector('#curve-reward')?.dataset.points) >= 2")
    first = _points(page, "reward")
    page.wait_for_function(f"Number(document.querySelector('#curve-reward').dataset.points) > {first}")
    assert _points(page, "energy_j") >= first and _points(page, "satisfied_fraction") >= first
    assert "buildings" in page.text_content("#scene-caption")
    page.wait_for_selector("#episodes-table a[data-replay]")
    page.screenshot(path=str(tmp_path / "run.png"), full_page=True)
    page.screenshot(path=str(tmp_path / "run-top.png"))  # the viewport: scene and curves
    if os.environ.get("UAVRIS_UPDATE_SCREENSHOTS") == "1":
        README_SHOT.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tmp_path / "run-top.png", README_SHOT)

    # The runs table lists it as running, with its env-steps/s.
    page.click("#tabs a[data-path=runs]")
    page.wait_for_selector(f"#runs-table tr[data-run='{rid}'][data-status=running]")
    page.wait_for_function(f"Number(document.querySelector(\"#runs-table tr[data-run='{rid}'] "
                           f"td:nth-child(6)\").textContent) > 0")
    page.click(f"#runs-table tr[data-run='{rid}'] a")

    # Stop it from its page.
    page.click("#run-stop")
    page.wait_for_function("document.querySelector('#view').dataset.status === 'stopped'")
    assert httpx.get(f"{twin.url}/runs/{rid}").json()["status"] == "stopped"

    # Replay a finished episode from its MCAP file: scrub to the last slot.
    page.wait_for_selector("#episodes-table a[data-replay]")
    index = page.get_attribute("#episodes-table a[data-replay]", "data-replay")
    page.click(f"#episodes-table a[data-replay='{index}']")
    page.wait_for_function("Number(document.querySelector('#view').dataset.frames || 0) > 0")
    frames = int(page.get_attribute("#view", "data-frames"))
    assert frames == cfg["episode"]["length_slots"] + 1 == 13  # the reset and 12 slots
    assert page.get_attribute("#view", "data-slot") == "0"
    slider = page.locator("#replay-slider")
    slider.focus()
    page.keyboard.press("End")
    page.wait_for_function("document.querySelector('#view').dataset.slot === '12'")
    page.keyboard.press("ArrowLeft")
    page.wait_for_function("document.querySelector('#view').dataset.slot === '11'")
    # the map is redrawn on the next animation frame, after the view's slot changed
    page.wait_for_function(f"document.querySelector('#map').dataset.step === '{index}:11'")
    logged = httpx.get(f"{twin.url}/runs/{rid}/episodes/{index}/messages",
                       params={"topic": "/telemetry"}).json()["messages"][11]["data"]
    assert page.get_attribute("#map", "data-uav") == ",".join(
        f"{v:.1f}" for v in logged["uav_position_m"][0])
    page.screenshot(path=str(tmp_path / "replay.png"), full_page=True)
    _stop_and_release(twin, rid)


def test_dashboard_shows_sweeps_their_cells_compared_runs_and_the_nodes(twin, browser, tmp_path):
    """Sweeps (progress, per-cell mean +- interval as the gateway computes it, the runs,
    results.csv), several runs' curves overlaid, and the fleet's nodes, read from
    GET /sweeps, GET /runs/{id}/metrics and GET /nodes (#29)."""
    page, _problems = browser
    body = {"scenario": "dash-city", "algorithms": ["random", "static"], "seeds": [0],
            "episodes": 1, "num_envs": 2, "log_episodes": False,
            "grid": {"access.max_tx_power_dbm": [10.0, 20.0]}}
    r = httpx.post(f"{twin.url}/sweeps", json=body, timeout=10)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    page.goto(f"{twin.url}/#/sweeps")
    page.wait_for_selector(f"#sweeps-table tr[data-sweep='{sid}']")
    page.click(f"#sweeps-table tr[data-sweep='{sid}'] a")
    page.wait_for_function("document.querySelector('#view').dataset.status === 'completed'",
                           timeout=180_000)
    detail = httpx.get(f"{twin.url}/sweeps/{sid}", timeout=10).json()
    assert page.locator("#cells-table tbody tr").count() == len(detail["cells"]) == 4
    page.select_option("#sweep-metric", "energy_j")
    for cell in detail["cells"]:
        m = cell["metrics"]["energy_j"]
        text = page.text_content(f"#cells-table tr[data-cell='{cell['label']}']"
                                 f"[data-algorithm='{cell['algorithm']}'] td:nth-child(4)")
        assert text == f"{m['mean']:.0f} (n = 1)", (text, m)  # J >= 1000: no decimals
    assert page.locator("#sweep-runs tbody tr").count() == 4
    csv_text = httpx.get(twin.url + page.get_attribute("#sweep-csv", "href"), timeout=10).text
    assert len(csv_text.strip().splitlines()) == 1 + 4
    page.screenshot(path=str(tmp_path / "sweep.png"), full_page=True)
    rid = detail["runs"][0]["run_id"]
    page.click(f"#sweep-runs tr[data-run='{rid}'] a")
    page.wait_for_function(f"location.hash === '#/runs/{rid}'")
    page.wait_for_selector("#run-title")

    # two of the sweep's runs, ticked in the runs table, compared: one line each
    page.click("#tabs a[data-path=runs]")
    a, b = detail["runs"][0]["run_id"], detail["runs"][1]["run_id"]
    assert page.is_disabled("#compare-button")
    page.check(f"#runs-table input[data-compare='{a}']")
    assert page.is_disabled("#compare-button")  # one run is no comparison
    page.check(f"#runs-table input[data-compare='{b}']")
    page.click("#compare-button")
    page.wait_for_function("document.querySelector('#view').dataset.compared === '2'")
    assert page.evaluate("location.hash") == f"#/compare/{a},{b}"
    assert page.get_attribute("#compare-reward", "data-series") == "2"
    assert page.get_attribute("#compare-reward", "data-points") == "1,1"  # one episode each
    assert a in page.text_content("#compare-legend") and b in page.text_content("#compare-legend")
    page.screenshot(path=str(tmp_path / "compare.png"), full_page=True)

    page.click("#tabs a[data-path=nodes]")
    page.wait_for_selector("#nodes-table tr[data-kind=sim]")
    page.wait_for_selector("#nodes-table tr[data-kind=agent]")
    nodes = httpx.get(f"{twin.url}/nodes", timeout=10).json()["nodes"]
    assert page.locator("#nodes-table tbody tr").count() == len(nodes)
    page.screenshot(path=str(tmp_path / "nodes.png"), full_page=True)


def test_with_a_token_mutations_fail_visibly_until_it_is_given(tmp_path, browser):
    """A gateway with UAVRIS_API_TOKEN (no Zenoh: runs stay queued)."""
    page, problems = browser
    port = free_port()
    env = {**os.environ, "UAVRIS_DATA_DIR": str(tmp_path / "data"),
           "UAVRIS_API_PORT": str(port), "UAVRIS_API_TOKEN": "s3cret",
           "UAVRIS_API_NICENESS": "0"}
    from uavris_common.launcher import Child

    api = Child("api", [sys.executable, "-m", "uavris_common.cli", "api", "--no-zenoh"], env,
                tmp_path / "api.log")
    url = f"http://127.0.0.1:{port}"
    try:
        def up():
            assert api.alive, api.tail()
            try:
                return httpx.get(f"{url}/health", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False
        wait_for(up, 30, "token gateway")
        page.goto(url)
        page.wait_for_selector("select[name=scenario] option[value=small]", state="attached")
        page.select_option("select[name=scenario]", "small")
        page.click("#start-form button[type=submit]")
        page.wait_for_selector("#error:not([hidden])")
        assert "401" in page.text_content("#error")
        assert page.is_visible("#token-panel")
        assert httpx.get(f"{url}/runs").json()["runs"] == []  # nothing was created
        page.fill("#token-input", "s3cret")
        page.click("#token-form button[type=submit]")
        page.click("#start-form button[type=submit]")
        page.wait_for_function("location.hash.startsWith('#/runs/run-')")
        page.wait_for_function("document.querySelector('#view').dataset.status === 'queued'")
        runs = httpx.get(f"{url}/runs").json()["runs"]
        assert [r["status"] for r in runs] == ["queued"]
        page.screenshot(path=str(tmp_path / "token.png"), full_page=True)
        # The one console error this test provokes: Chromium logs the refused POST.
        expected = f"console: Failed to load resource: the server responded with a status of " \
                   f"401 (Unauthorized) ({url}/runs)"
        assert problems.count(expected) == 1, problems
        problems.remove(expected)
        page.goto("about:blank")  # leave the page before its gateway goes away
    finally:
        api.terminate()
        api.wait(10)


def test_dashboard_mirrors_a_shadow_run_with_its_advice(twin, browser):
    """A shadow run of twin 'dash-twin': a vehicle's poses arrive on the ingest key (as
    `uavris mavlink` publishes them), the run's map puts the UAV there, the agent's
    advice is drawn, and the MAVLink bridge's status shows in the caption."""
    import threading

    from uavris_common import topics
    from uavris_common.bus import ZenohBus
    from uavris_common.ingest import BridgeStatus, UavPose, encode_ingest
    from uavris_common.settings import Settings

    page, _problems = browser
    bus = ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[twin.endpoint],
                            zenoh_listen=[]))
    cfg = httpx.get(f"{twin.url}/scenarios/dash-city").json()["config"]
    x = (cfg["area"]["x_min_m"] + cfg["area"]["x_max_m"]) / 2 + 7.0
    y = (cfg["area"]["y_min_m"] + cfg["area"]["y_max_m"]) / 2 - 5.0
    stop = threading.Event()

    def vehicle():
        while not stop.wait(0.05):
            bus.publish(topics.ingest_uav("dash-twin"), encode_ingest(UavPose(
                twin="dash-twin", t_s=time.time(), position_m=[x, y, 100.0])),
                reliable_block=False)
            bus.publish(topics.ingest_bridge("dash-twin"), encode_ingest(BridgeStatus(
                twin="dash-twin", t_s=time.time(), connection="udpin:127.0.0.1:14550",
                vehicle_alive=True, heartbeat_age_s=0.1, poses_published=3,
                commanding=False, commands_sent=0, commands_refused=0)),
                reliable_block=False)

    feed = threading.Thread(target=vehicle, daemon=True)
    feed.start()
    try:
        r = httpx.post(f"{twin.url}/runs", json={
            "scenario": "dash-city", "algorithm": "random", "episodes": 20, "num_envs": 1,
            "shadow_twin": "dash-twin"}, timeout=10)
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        page.goto(f"{twin.url}/#/runs/{rid}")
        page.wait_for_function(f"(document.querySelector('#map').dataset.uav || '')"
                               f".startsWith('{x:.1f},{y:.1f}')")
        page.wait_for_function("document.querySelector('#map').dataset.advice")
        ax, ay, az = (float(v) for v in page.get_attribute("#map", "data-advice").split(","))
        assert cfg["area"]["x_min_m"] <= ax <= cfg["area"]["x_max_m"]
        assert cfg["area"]["y_min_m"] <= ay <= cfg["area"]["y_max_m"]
        assert az == pytest.approx(cfg["uav"]["altitude_m"])
        page.wait_for_function("document.querySelector('#scene-caption').dataset.vehicle "
                               "=== 'alive'")
        assert "vehicle alive" in page.text_content("#scene-caption")
        _stop_and_release(twin, rid)
    finally:
        stop.set()
        feed.join(2)
        bus.close()
