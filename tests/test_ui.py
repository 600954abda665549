"""The /ui page in a real headless Chromium against the real server: it loads the example episode,
calls POST /v1/forecast at each step, and draws a forecast per candidate (checked on the canvas's
pixels); an uploaded CoMaD data.json replays too. A screenshot goes to test-artifacts/ui.png.

Needs Debian's chromium (`apt-get install -y chromium`) and the `playwright` Python package (its
own browser download is not used); skipped with the reason when either is missing.
"""

from __future__ import annotations

import json

import shutil
from pathlib import Path

import httpx
import pytest

from tests.conftest import run_server

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"
SNAPSHOT_DATA = REPO.parent / "shared" / "data" / "comad_snapshot" / "cabinet" / "HR" / "data.json"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run"]
CANDIDATES = 6  # recorded, hold, toward, away, left, right
HISTORY, EXAMPLE_FRAMES = 15, 45  # the page's history length; frames in the bundled example episode


def test_page_and_examples_are_served(server):
    page = httpx.get(server.url + "/ui", follow_redirects=True)
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "app.js" in page.text and "<canvas" in page.text
    for asset, kind in (("app.js", "javascript"), ("style.css", "css")):
        response = httpx.get(f"{server.url}/ui/{asset}")
        assert response.status_code == 200 and kind in response.headers["content-type"]
    listing = httpx.get(server.url + "/ui/examples/").json()["examples"]
    assert [e["name"] for e in listing] == ["comad-cabinet-hr"]
    episode = httpx.get(server.url + listing[0]["url"]).json()
    assert len(episode["human"]) == EXAMPLE_FRAMES and len(episode["human"][0]) == 27 and len(episode["robot"][0]) == 6
    assert httpx.get(server.url + "/ui/examples/nothing").status_code == 404


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM}: apt-get install -y chromium")
    with sync_api.sync_playwright() as playwright:
        try:
            chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS, headless=True)
        except Exception as error:
            pytest.skip(f"Chromium at {CHROMIUM} cannot be launched: {error}")
        yield chromium
        chromium.close()


COLOURED_PIXELS = """() => {
  const c = document.getElementById('scene');
  const data = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let coloured = 0, blue = 0;
  for (let i = 0; i < data.length; i += 4) {
    const [r, g, b] = [data[i], data[i + 1], data[i + 2]];
    if (Math.max(r, g, b) - Math.min(r, g, b) > 60) coloured++;
    if (b > 150 && r < 80) blue++;
  }
  return {coloured, blue, total: data.length / 4};
}"""

SWATCH_ON_CANVAS = """() => {
  // Is each ranked candidate's clearance colour (the table's swatch) somewhere on the canvas?
  const c = document.getElementById('scene');
  const data = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const found = [];
  for (const s of document.querySelectorAll('#candidates .swatch')) {
    const [r, g, b] = s.style.background.match(/\\d+/g).map(Number);
    let hit = false;
    for (let i = 0; i < data.length && !hit; i += 4)
      hit = Math.abs(data[i] - r) + Math.abs(data[i + 1] - g) + Math.abs(data[i + 2] - b) < 12 && data[i + 3] > 200;
    found.push(hit);
  }
  return found;
}"""


def test_page_calls_the_api_and_draws_forecasts(server, browser):
    page = browser.new_page(viewport={"width": 1200, "height": 920})
    errors, forecast_posts = [], []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on("request", lambda r: forecast_posts.append(r) if r.url.endswith("/v1/forecast") and r.method == "POST" else None)
    page.goto(server.url + "/ui/?speed=4")
    page.wait_for_function("Number(document.getElementById('scene').dataset.responses) >= 5", timeout=30_000)
    data = page.evaluate("Object.assign({}, document.getElementById('scene').dataset)")
    assert int(data["drawnForecasts"]) == CANDIDATES
    assert int(data["drawnPolylines"]) == CANDIDATES * 4 * 2  # four hand/wrist paths per candidate, two views
    # Each answer is drawn at the next step, and the example loops: after n answers the page shows step
    # HISTORY - 1 + (n - 1) mod (frames - HISTORY + 1). The dataset is read in one go, so n and the step agree
    # however late the wait above noticed the fifth answer.
    first, steps = HISTORY - 1, EXAMPLE_FRAMES - HISTORY + 1
    assert data["model"] == "interact"
    assert int(data["step"]) == first + (int(data["responses"]) - 1) % steps, data
    assert len(forecast_posts) >= 5
    body = forecast_posts[0].post_data_json
    assert len(body["human_history"]) == 15 and len(body["robot_history"]["keypoints"]) == 15
    assert [c["id"] for c in body["candidates"]] == ["recorded", "hold", "toward", "away", "left", "right"]

    pixels = page.evaluate(COLOURED_PIXELS)
    assert pixels["coloured"] > 0.002 * pixels["total"], pixels  # forecasts and goals drawn in colour
    assert pixels["blue"] > 50, pixels  # the robot's keypoints
    page.click("#play")  # pause, so the canvas and the table show the same step
    page.wait_for_timeout(400)
    assert all(page.evaluate(SWATCH_ON_CANVAS)), "a candidate's clearance colour is missing from the canvas"
    rows = page.locator("#candidates tbody tr")
    assert rows.count() == CANDIDATES

    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "ui.png"), full_page=True)
    assert (ARTIFACTS / "ui.png").stat().st_size > 10_000
    assert not errors, errors
    page.close()


def test_page_asks_for_a_token_and_uses_it(browser):
    """With authentication on (and the page's own path open), the page says it needs a token, and
    once one is typed in, its API calls carry it and forecasts are drawn."""
    env = {"INTERACT_AUTH_TOKENS": "s3cret-token", "INTERACT_AUTH_OPEN_PATHS": "/v2/health/*,/ui*"}
    with run_server(env=env) as srv:
        page = browser.new_page(viewport={"width": 1200, "height": 920})
        seen = []
        page.on("request", lambda r: seen.append(r.headers.get("authorization")) if r.url.endswith("/v1/forecast") else None)
        page.goto(srv.url + "/ui/?speed=4")
        page.wait_for_function("document.getElementById('status').textContent.includes('bearer token')",
                               timeout=30_000)
        assert page.evaluate("document.getElementById('scene').dataset.responses") == "0"
        before = len(seen)  # the calls made without a token, refused
        assert before >= 1 and not any(seen)
        page.fill("#token", "s3cret-token")
        page.dispatch_event("#token", "change")
        page.wait_for_function("Number(document.getElementById('scene').dataset.responses) >= 3", timeout=30_000)
        assert len(seen) > before and all(h == "Bearer s3cret-token" for h in seen[before:]), seen
        assert page.evaluate("document.getElementById('scene').dataset.model") == "interact"
        page.close()


def upload(browser, url: str, episode: Path):
    """A /ui page at ``url`` that has drawn its first forecast and then been given ``episode`` (a
    CoMaD data.json); and the list its page errors go to."""
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.goto(url)
    page.wait_for_function("Number(document.getElementById('scene').dataset.responses) >= 1", timeout=30_000)
    page.set_input_files("#upload", str(episode))
    return page, errors


@pytest.mark.skipif(not SNAPSHOT_DATA.is_file(), reason="the CoMaD snapshot is not here")
def test_uploaded_comad_episode_replays(server, browser):
    page, errors = upload(browser, server.url + "/ui/?speed=4&model=interact-marginal", SNAPSHOT_DATA)
    page.wait_for_function("document.getElementById('status').textContent.startsWith('data.json')", timeout=10_000)
    before = int(page.evaluate("document.getElementById('scene').dataset.responses"))
    page.wait_for_function(f"Number(document.getElementById('scene').dataset.responses) >= {before + 3}", timeout=30_000)
    data = page.evaluate("Object.assign({}, document.getElementById('scene').dataset)")
    assert data["model"] == "interact-marginal" and int(data["drawnForecasts"]) == CANDIDATES
    assert not errors, errors
    page.close()


@pytest.mark.skipif(not SNAPSHOT_DATA.is_file(), reason="the CoMaD snapshot is not here")
def test_an_episode_with_lost_markers_replays_and_says_what_was_filled(server, browser, tmp_path):
    raw = json.loads(SNAPSHOT_DATA.read_text())
    for frame in range(len(raw["Person_1"])):
        if frame % 40 < 8:  # the left wrist (point 5) out of view for 8 of every 40 frames
            raw["Person_1"][frame][5] = [0.0, 0.0, 0.0]
    lost = tmp_path / "data.json"
    lost.write_text(json.dumps(raw))
    page, errors = upload(browser, server.url + "/ui/?speed=4", lost)
    page.wait_for_function("document.getElementById('status').textContent.includes('lost marker points filled')",
                           timeout=30_000)
    assert not errors, errors
    page.close()


@pytest.mark.skipif(not SNAPSHOT_DATA.is_file(), reason="the CoMaD snapshot is not here")
def test_examples_come_from_the_model_store_and_comad_folders(tmp_path):
    """Episodes published with a model (`<store>/<model>/<version>/examples/`) are listed, and a
    CoMaD episode folder is served at 15 Hz like the shipped one."""
    from server.ui.router import Examples, example_folders

    store = tmp_path / "store"
    episode = store / "interact" / "1" / "examples" / "cabinet" / "HR"
    episode.mkdir(parents=True)
    (episode / "data.json").write_bytes(SNAPSHOT_DATA.read_bytes())
    examples = Examples(lambda: example_folders(store))
    assert [e["name"] for e in examples.listing()] == ["comad-cabinet-hr", "cabinet-HR"]
    converted, shipped = examples.load("cabinet-HR"), examples.load("comad-cabinet-hr")
    assert converted["human"] == shipped["human"] and converted["robot"] == shipped["robot"]


def test_arm_mode_sends_joints_and_draws_the_links(server, browser):
    """The shipped example carries the arm's joint angles: with ?arm=1 the page sends them, the
    answer carries the arm's clearance, and the arm's links are drawn from GET /v1/robots."""
    page = browser.new_page(viewport={"width": 1200, "height": 920})
    seen = {"errors": [], "posts": []}
    page.on("pageerror", lambda error: seen["errors"].append(str(error)))
    page.on("request", lambda r: r.url.endswith("/v1/forecast") and r.method == "POST" and seen["posts"].append(r))
    page.goto(server.url + "/ui/?speed=4&arm=1")
    page.wait_for_function("Number(document.getElementById('scene').dataset.responses) >= 3", timeout=30_000)
    assert int(page.evaluate("document.getElementById('scene').dataset.drawnLinks")) == 2 * 11  # 11 capsules, 2 views
    body = seen["posts"][0].post_data_json
    assert len(body["robot_history"]["joint_positions"]) == 15 and body["robot"] == "fr3"
    assert [sorted(set(c) - {"id"}) for c in body["candidates"][:2]] == [["joint_positions"], ["joint_positions"]]
    page.click("#play")
    page.wait_for_timeout(400)
    cells = page.locator("#candidates tbody tr").all_inner_texts()
    assert len(cells) == CANDIDATES and sum("panda_" in row for row in cells) == 2, cells  # the two joint-space goals
    assert all(page.evaluate(SWATCH_ON_CANVAS)), "a candidate's clearance colour is missing from the canvas"
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "ui-arm.png"), full_page=True)
    assert not seen["errors"], seen["errors"]
    page.close()
