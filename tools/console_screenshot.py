"""Drive the operator's console in a real browser: ``python -m lightstage.tools.console_screenshot OUT.png``.

Launches the simulated capture graph, attaches ``lightstage console`` to it, opens the page in headless
Chromium (Debian's ``chromium``, driven by playwright through its executable path), starts a session from
the page's button, waits for the live previews to change and the maps to arrive, and saves a screenshot
(the README's). ``drive`` is what the console's browser test runs too.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise RuntimeError("no chromium on PATH (`make install` installs Debian's chromium package)")
    return path


def drive(port: int, screenshot: Path, timeout_s: float = 90.0) -> dict:
    """Open the console on ``port``, start a session, watch it; returns what the page showed."""
    from playwright.sync_api import sync_playwright

    seen: dict = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(f"http://127.0.0.1:{port}/", timeout=timeout_s * 1000)
            page.wait_for_selector("#nodes tbody tr", timeout=timeout_s * 1000)
            page.wait_for_function("document.getElementById('conn').textContent === 'live'")
            seen["nodes"] = sorted(page.locator("#nodes tbody tr").evaluate_all(
                "rows => rows.map(r => r.dataset.node)"))
            # the console hears the light controller (its own Stats count lights/stats coming in): its
            # latest-mode subscriptions have joined, so the session started next is not missed
            page.wait_for_function("[...document.querySelectorAll('#rates tbody tr')].some(r => "
                                   "r.cells[0].textContent === 'console' && r.cells[1].textContent === 'lights/stats')",
                                   timeout=timeout_s * 1000)
            sessions = []
            for _ in range(2):  # a second session: the previews must follow it
                page.click("#start")
                page.wait_for_function("old => { const s = document.getElementById('session').textContent;"
                                       " return s.includes('complete') && !old.includes(s.split(' ')[1]); }",
                                       arg=" ".join(sessions) or "-", timeout=timeout_s * 1000)
                sessions.append(page.locator("#session").inner_text().split(" ")[1])
                page.wait_for_selector("figure.cam img", timeout=timeout_s * 1000)
            # the previews follow the second session: they say whose frame they show (the pixels of its last
            # frame may well be those of the first session's, 8-bit and at the same light)
            page.wait_for_function("s => { const f = document.querySelector('figure.cam');"
                                   " return f && f.dataset.session === s; }", arg=sessions[-1],
                                   timeout=timeout_s * 1000)
            seen["previews_follow_the_second_session"] = True
            seen["sessions"] = sessions
            page.wait_for_function("s => [...document.querySelectorAll('figure.map figcaption')]"
                                   ".some(c => c.textContent.includes(s))", arg=sessions[-1],
                                   timeout=timeout_s * 1000)
            seen["maps"] = sorted(page.locator("figure.map").evaluate_all("fs => fs.map(f => f.dataset.map)"))
            page.wait_for_selector("figure.validation", timeout=timeout_s * 1000)
            seen["validation"] = page.locator("figure.validation").first.evaluate(
                "f => ({status: f.dataset.status, images: [...f.querySelectorAll('img')].map(i => i.dataset.kind),"
                " rmse: (f.querySelector('.rmse') || {}).textContent || ''})")
            seen["session"] = page.locator("#session").inner_text()
            seen["pattern"] = page.locator("#pattern").inner_text()
            time.sleep(0.5)  # one more update: the last frame's preview
            page.screenshot(path=str(screenshot), full_page=True)
        finally:
            browser.close()
    return seen


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="the screenshot (.png)")
    ap.add_argument("--resolution", type=int, default=160)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="lsc-") as d:
        env = dict(os.environ, LIGHTSTAGE_RUN_DIR=d)
        cli = [sys.executable, "-m", "lightstage.tools.cli"]
        graph = subprocess.Popen([*cli, "launch", "sim_capture", f"resolution:={args.resolution}",
                                  f"output_dir:={Path(d) / 'maps'}"], env=env, start_new_session=True,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port = free_port()
        console = None
        try:
            time.sleep(5)
            console = subprocess.Popen([*cli, "console", "--port", str(port)], env=env, start_new_session=True,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(4)
            print(drive(port, Path(args.out)))
        finally:
            for proc in (console, graph):
                if proc is not None and proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGINT)
                    proc.wait(15)
    return 0


if __name__ == "__main__":
    sys.exit(main())
