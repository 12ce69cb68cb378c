"""The live dashboard at `GET /`, in real headless Chromium against a `taskanchor serve` process:
it lists the sessions a test stepped and follows them as they step, and with API keys a page
shows only the sessions of the key it was given. Screenshots are kept under the test's tmp dir."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
from support.browser import chromium_page
from support.tiny_policy import tiny_observation

from taskanchor_client import codec

MSGPACK = {"content-type": "application/msgpack"}
KEY_A, KEY_B = "key-a-0123456789", "key-b-0123456789"
ROWS = "#sessions tbody tr"


def _open(url: str, instruction: str, key: str | None = None) -> str:
    headers = {"authorization": f"Bearer {key}"} if key else {}
    reply = httpx.post(f"{url}/v1/sessions", json={"instruction": instruction}, headers=headers)
    reply.raise_for_status()
    return reply.json()["session_id"]


def _step(url: str, session_id: str, steps: range, key: str | None = None) -> None:
    rng = np.random.default_rng(0)
    headers = {**MSGPACK, **({"authorization": f"Bearer {key}"} if key else {})}
    for step in steps:
        body = codec.packb({"step": step, "observation": tiny_observation(rng)})
        path = f"{url}/v1/sessions/{session_id}/act"
        httpx.post(path, content=body, headers=headers, timeout=30).raise_for_status()


def _steps_shown(page) -> dict[str, str]:
    rows = page.locator(ROWS)
    return {
        rows.nth(i).get_attribute("data-session"): rows.nth(i).locator("td.step").inner_text()
        for i in range(rows.count())
    }


@pytest.fixture
def serve_tiny(spawn_server, tiny_checkpoint):
    def start(*flags: str):
        argv = ["taskanchor", "serve", "--checkpoint", str(tiny_checkpoint), "--no-grpc"]
        return spawn_server([*argv, *flags])

    return start


def test_the_dashboard_lists_stepped_sessions_and_follows_them(serve_tiny, tmp_path):
    with serve_tiny() as server:
        url = server.http_url
        opened = {_open(url, f"task {i}"): i + 1 for i in range(3)}
        for session_id, steps in opened.items():
            _step(url, session_id, range(steps))
        expected = {sid[:8]: str(steps) for sid, steps in opened.items()}
        errors: list[str] = []
        with chromium_page(errors) as page:
            page.goto(url + "/")
            page.wait_for_function(f"document.querySelectorAll('{ROWS}').length === 3")
            assert _steps_shown(page) == expected
            assert page.locator("#policy").inner_text().startswith("taskanchor")
            assert page.locator("#transports tbody tr td").first.inner_text() == "http"
            assert page.locator("svg.sparkline polyline").count() >= 2  # 2 and 3 steps: lines
            page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)
            first = next(iter(opened))
            _step(url, first, range(1, 2))  # one more step of the first session
            expected[first[:8]] = "2"
            page.wait_for_function(
                f"[...document.querySelectorAll('{ROWS}')].some("
                f"r => r.dataset.session === '{first[:8]}'"
                " && r.querySelector('td.step').textContent === '2')"
            )
            assert _steps_shown(page) == expected
        assert errors == []


def test_with_api_keys_a_page_shows_only_its_keys_sessions(serve_tiny, tmp_path):
    with serve_tiny("--api-key", KEY_A, "--api-key", KEY_B) as server:
        url = server.http_url
        mine = [_open(url, "mine", KEY_A) for _ in range(2)]
        theirs = _open(url, "theirs", KEY_B)
        _step(url, mine[0], range(2), KEY_A)
        _step(url, theirs, range(1), KEY_B)
        assert httpx.get(f"{url}/v1/dashboard").status_code == 401
        errors: list[str] = []
        with chromium_page(errors) as page:
            page.goto(url + "/")
            page.wait_for_selector("#login", state="visible")
            assert page.locator(ROWS).count() == 0
            page.fill("#key", KEY_A)
            page.click("#login button")
            page.wait_for_function(f"document.querySelectorAll('{ROWS}').length === 2")
            shown = _steps_shown(page)
            assert set(shown) == {sid[:8] for sid in mine} and theirs[:8] not in shown
            assert "theirs" not in page.locator("#sessions").inner_text()
            page.screenshot(path=str(tmp_path / "dashboard-key-a.png"), full_page=True)
        # the page's own failed probe before the key was given is its only console error
        assert all("401" in error for error in errors)
