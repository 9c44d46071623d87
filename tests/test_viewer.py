"""The episode page in a real browser: headless Chromium (Debian's package), driven by Playwright. A real
active-inference episode (``aifdrive run``, small M and N) and a rule-based one: the page loads offline with no
console error, step k puts the ego marker where trace.csv has it, the EFE table and the sentence are the
trace's, and a screenshot is taken. Not skipped where Chromium is missing: it fails, naming how to install it."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from aifdrive.agents import explain, preferences
from aifdrive.cli import app
from aifdrive.evaluation import trace
from aifdrive.viz import viewer

runner = CliRunner()
EGO_RGB = (0x2F, 0x6F, 0xDF)


def chromium_path() -> str:
    path = viewer.chromium_path()
    if not path:
        pytest.fail("the browser test needs Chromium: apt-get install -y chromium (or set AIFDRIVE_CHROMIUM)")
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two run folders: active inference (M = N = 8, 40 steps, sudden stop) and rule-based (M = 8)."""
    root = tmp_path_factory.mktemp("viewer")
    out = {}
    for agent, extra in (("active_inference", ["--particles", "8", "--policies", "8"]), ("rule_based", ["--policies", "8"])):
        out[agent] = root / agent
        args = ["run", "--agent", agent, "--mode", "sudden_stop", "--seed", "0", "-p", "max_steps=40", "--no-gif",
                *extra, "--out", str(out[agent])]  # fmt: skip
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), headless=True, args=list(viewer.CHROMIUM_ARGS))
        yield b
        b.close()


def open_page(browser, run_dir: Path):
    """The page of ``run_dir``, with every console error, page error and network request recorded."""
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    seen = {"errors": [], "requests": []}
    page.on("console", lambda m: seen["errors"].append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: seen["errors"].append(str(e)))
    page.on("request", lambda r: seen["requests"].append(r.url))
    page.goto((run_dir / viewer.PAGE).as_uri())
    return page, seen


def pixel(page, xy: str):
    x, y = (int(v) for v in xy.split(","))
    return tuple(page.evaluate(f"Array.from(document.getElementById('scene').getContext('2d').getImageData({x}, {y}, 1, 1).data)")[:3])


def test_the_page_of_a_real_episode_follows_its_trace(runs, browser, tmp_path):
    run_dir = runs["active_inference"]
    rows = trace.read_trace_csv(run_dir / "trace.csv")
    page, seen = open_page(browser, run_dir)
    k = min(23, len(rows) - 1)
    for _ in range(k):
        page.keyboard.press("ArrowRight")
    assert page.evaluate("window.viewer.step") == k
    ds = page.evaluate("Object.assign({}, document.getElementById('scene').dataset)")
    assert (float(ds["egoXM"]), float(ds["egoYM"])) == pytest.approx((rows[k]["ego_x_m"], rows[k]["ego_y_m"]), abs=1e-3)
    assert pixel(page, ds["egoPx"]) == EGO_RGB  # the ego is drawn where the page says
    for name in preferences.TERMS:  # the drawn terms are the trace's (2 decimals on the page)
        assert float(page.inner_text(f"#efe-chosen-{name}")) == pytest.approx(rows[k][f"efe_{name}"], abs=6e-3)
        assert float(page.inner_text(f"#efe-runner-{name}")) == pytest.approx(rows[k][f"runner_up_efe_{name}"], abs=6e-3)
    r = rows[k]
    want = explain.sentence(r["action_lon_mps2"], {n: r[f"efe_{n}"] for n in preferences.TERMS},
                            {n: r[f"runner_up_efe_{n}"] for n in preferences.TERMS}, r["runner_up_lon_mps2"], r["hidden_share"])  # fmt: skip
    assert page.inner_text("#why") == want
    page.keyboard.press("ArrowLeft")
    assert page.evaluate("window.viewer.step") == k - 1
    page.evaluate(f"window.viewer.setStep({len(rows) - 1})")
    assert page.inner_text("#efe") == "the final state: not acted on"
    shot = tmp_path / "episode.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 20_000
    assert seen["errors"] == []
    assert all(u.startswith("file://") for u in seen["requests"]), seen["requests"]  # nothing from the network


def test_a_baseline_page_shows_the_scene_and_its_plan(runs, browser):
    page, seen = open_page(browser, runs["rule_based"])
    data = page.evaluate("window.viewer.data")
    assert "plan" in data and "tracked" in data and "particles" not in data and "why" not in data
    page.evaluate("window.viewer.setStep(10)")
    ds = page.evaluate("Object.assign({}, document.getElementById('scene').dataset)")
    assert pixel(page, ds["egoPx"]) == EGO_RGB
    assert seen["errors"] == []


def test_the_page_is_one_offline_file(runs):
    html = (runs["active_inference"] / viewer.PAGE).read_text()
    assert "<script src" not in html and "http://" not in html and "https://" not in html
    data = viewer.page_data(runs["active_inference"])
    assert data["n"] == len(trace.read_trace_csv(runs["active_inference"] / "trace.csv"))
    assert len(data["particles"][5]) <= viewer.MAX_PARTICLES and len(data["top"][5]) == 4
    assert data["why"][-1] == "the final state: not acted on"  # its info repeats the step before


def test_view_rebuilds_the_page_and_refuses_a_folder_that_is_not_a_run(runs, tmp_path):
    run_dir = runs["rule_based"]
    (run_dir / viewer.PAGE).unlink()
    res = runner.invoke(app, ["view", str(run_dir)])
    assert res.exit_code == 0 and (run_dir / viewer.PAGE).exists() and "MB" in res.output
    res = runner.invoke(app, ["view", str(tmp_path)])
    assert res.exit_code == 2 and "RUN_DIR" in res.output and "trace.csv" in res.output
    assert not (tmp_path / viewer.PAGE).exists()


def test_the_config_records_the_world(runs):
    cfg = json.loads((runs["active_inference"] / "config.json").read_text())
    assert cfg["world"]["max_steps"] == 40


def test_the_trace_has_the_measured_detection(runs):
    rows = trace.read_trace_csv(runs["active_inference"] / "trace.csv")
    seen = np.array([r["det_seen"] for r in rows])
    vis = np.array([r["ped_visible"] for r in rows])
    assert np.array_equal(seen, vis)  # a noiseless, faultless sensor reports exactly what is in view
