"""A headless Chromium for the console tests (Debian's package, driven by Playwright).

:func:`chromium` yields a Playwright browser; the tests that need it are skipped, with the
reason, only when the browser or Playwright is missing (CI installs both: ``.ci/run``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = "/usr/bin/chromium"
#: No network beyond the page, no first-run work, no GPU: the same on every machine.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
#: Where the screenshots go: docs/figures of this checkout (the README shows console.png).
FIGURES = Path(__file__).resolve().parents[2] / "docs" / "figures"
VIEWPORT = {"width": 1400, "height": 900}


def skip_without_browser() -> None:
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is missing (Debian's chromium package; .ci/run installs it)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed (the 'test' extra)")


@contextmanager
def chromium() -> Iterator[Any]:
    """A headless Chromium (closed at the end)."""
    skip_without_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def open_page(browser: Any, url: str) -> Any:
    """A new page at ``url``; JavaScript errors fail the test at once."""
    page = browser.new_page(viewport=VIEWPORT)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.errors = errors  # the test asserts it stays empty
    return page
