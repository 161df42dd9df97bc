"""End to end: the demo on loopback, driven in headless Chromium (Playwright on Debian's chromium).

One question on a generated scene with the scripted universal teacher (``ScriptedTeacher``; the
point-and-segment script where the teacher is not importable) and real served tools. The page must show the
streamed turns, at least one tool overlay image actually decoded by the browser, the final answer (the one the
server recorded), the reward, and a busy Toolshed panel; then an upload of a large WebP is normalised, and
the trace browser lists and opens the run. Screenshots go to ``results/demo/`` (git-ignored).
"""

from __future__ import annotations

import json
import shutil

import pytest

from spacetools.demo.policies import PolicyRegistry
from spacetools.demo.server import DemoConfig, DemoServer

from .conftest import REPO

SCREENSHOTS = REPO / "results" / "demo"


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture
def browser():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install '.[demo]')")
    executable = _chromium()
    if executable is None:
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=["--no-sandbox", "--disable-gpu"])
        yield browser
        browser.close()


@pytest.fixture
def demo(tiny_results, demo_toolshed, tmp_path):
    config = DemoConfig(port=0, results_dirs=[str(tiny_results)], runs_dir=str(tmp_path / "runs"), tool_config=None)
    server = DemoServer(config, toolshed=demo_toolshed).start()
    yield server
    server.stop()


def test_a_question_streams_with_real_tools_in_a_browser(browser, demo, tmp_path):
    policy = "scripted_teacher" if PolicyRegistry.teacher_class() is not None else "scripted_tools"
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page_errors: list[str] = []
    page.on("pageerror", lambda error: page_errors.append(str(error)))
    page.goto(demo.url)
    page.wait_for_selector("body[data-ready=true]", timeout=30_000)
    assert page.input_value("#split") == "data/test"
    assert page.locator("#scene-list option").count() == 3
    page.select_option("#policy", policy)
    question = page.input_value("#question")
    assert question.endswith("Answer yes or no.")

    page.click("#run-button")
    page.wait_for_selector("#final .answer", timeout=120_000)
    page.wait_for_function("() => [...document.querySelectorAll('img.overlay')].some(i => i.complete && i.naturalWidth > 0)",
                           timeout=30_000)
    answer = page.inner_text("#final .answer")
    turns = page.locator("#stream .turn").count()
    overlays = page.locator("#stream img.overlay").count()
    assert answer.strip() and answer != "(no answer)"
    assert turns >= 2 and overlays >= 1
    assert page.locator("#stream .question-card .question-text").inner_text() == question
    assert page.locator("#stream .call .name").first.inner_text().split(".")[0] in ("point1", "point2", "sam2",
                                                                                      "depth_estimator", "image_ops")
    assert "reward" in page.inner_text("#final .badge") or page.inner_text("#final .badge") == "unscored"
    page.wait_for_function("() => document.querySelector('#toolshed-state').textContent.startsWith('ready')")
    page.wait_for_function("() => [...document.querySelectorAll('#toolshed-tools tbody tr td:nth-child(4)')]"
                           ".some(td => Number(td.textContent) > 0)", timeout=10_000)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "e2e_run.png"), full_page=True)

    recorded = [json.loads(line) for line in (tmp_path / "runs" / "trajectories.jsonl").read_text().splitlines()]
    assert len(recorded) == 1 and recorded[0]["policy"] == policy
    assert recorded[0]["final_answer"] == answer and len(recorded[0]["turns"]) == turns
    assert sum(len(call["image_paths"]) for turn in recorded[0]["turns"] for call in turn["calls"]) == overlays

    # An upload of any size and format is normalised (here a 3000 x 1500 WebP).
    from PIL import Image

    upload = tmp_path / "wide.webp"
    Image.new("RGB", (3000, 1500), (30, 160, 90)).save(upload, "WEBP")
    page.check("input[name=source][value=upload]")
    page.set_input_files("#upload-input", str(upload))
    page.wait_for_function("() => document.querySelector('#upload-info').textContent.includes('768×384')")
    assert "WEBP 3000×1500" in page.inner_text("#upload-info")

    # The trace browser lists the run, filters it by tool, and opens it with its overlays.
    page.click("#tab-traces")
    page.wait_for_selector("#trace-list tbody tr", timeout=10_000)
    first_tool = recorded[0]["turns"][0]["calls"][0]["name"].split(".")[0]
    page.select_option("#f-tool", first_tool)
    page.wait_for_function("() => document.querySelector('#trace-summary').textContent.startsWith('1 trajector')")
    page.locator("#trace-list tbody tr").first.click()
    page.wait_for_selector("#trace-detail #final .answer")
    assert page.inner_text("#trace-detail #final .answer") == answer
    page.wait_for_function("() => [...document.querySelectorAll('#trace-detail img.overlay')]"
                           ".some(i => i.complete && i.naturalWidth > 0)", timeout=10_000)
    page.screenshot(path=str(SCREENSHOTS / "e2e_traces.png"), full_page=True)
    assert page_errors == [] and page.locator("#error-banner.hidden").count() == 1
