"""The dashboard in headless Chromium over WebDriver (Selenium + chromedriver).

Run by tests/dashboard_e2e.rs against a `dqdmp up` it started: upload a demonstration file,
learn, execute until 100 % and the report, cancel a second execution, and fail on any
JavaScript error (in the browser console, or caught by the page's own error hook). Saves a
screenshot of each step in --shots. Prints one JSON line at the end with what it did, for the
Rust side to check against the API.
"""

import argparse
import json
import os
import sys
import time

from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--chromium", required=True)
    ap.add_argument("--driver", required=True)
    ap.add_argument("--demo-file", required=True)
    ap.add_argument("--shots", required=True)
    ap.add_argument("--profile", required=True)
    a = ap.parse_args()

    opts = webdriver.ChromeOptions()
    opts.binary_location = a.chromium
    # No network beyond loopback: nothing in the background, no updates, no sync.
    for arg in [
        "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
        "--window-size=1400,1800", "--no-first-run", "--no-default-browser-check",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-extensions", "--disable-default-apps", f"--user-data-dir={a.profile}",
    ]:
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(executable_path=a.driver), options=opts)
    shots = []

    def shot(name: str) -> None:
        p = os.path.join(a.shots, f"{len(shots) + 1:02d}-{name}.png")
        d.save_screenshot(p)
        shots.append(p)

    def js(expr: str):
        return d.execute_script(f"return ({expr});")

    def until(what: str, expr: str, limit: float = 60.0):
        t0 = time.monotonic()
        while True:
            v = js(expr)
            if v:
                return v
            if time.monotonic() - t0 > limit:
                errors = js("window.__dqdmp && window.__dqdmp.errors")
                msgs = js("[...document.querySelectorAll('.msg')].map(e => e.id + ': ' + e.textContent).join(' | ')")
                raise AssertionError(f"timed out waiting for {what} ({expr}); page errors {errors}; messages {msgs}")
            time.sleep(0.1)

    def text(i: str) -> str:
        return f"document.getElementById('{i}').textContent"

    def type_into(i: str, value: str) -> None:
        e = d.find_element(By.ID, i)
        e.clear()
        e.send_keys(value)

    def click(i: str) -> None:
        d.find_element(By.ID, i).click()

    try:
        d.get(a.url)
        until("the page to start", "window.__dqdmp && window.__dqdmp.ready")
        until("both arms' live states",
              "document.querySelectorAll('#arms-table tbody tr[data-arm] .st-idle').length === 2")
        until("the services list", f"{text('services-list')}.includes('skills')")
        until("the arm event rate", f"{text('arms-rate')}.includes('events/s')")
        shot("loaded")

        # Upload, for the right arm.
        type_into("upload-name", "freiburg1_xyz")
        d.find_element(By.ID, "file-right").send_keys(a.demo_file)
        click("upload-btn")
        upload_msg = until("the upload", f"{text('upload-msg')}.startsWith('stored') && {text('upload-msg')}")
        demo_id = upload_msg.split()[1].rstrip(":")
        until("the demonstration in the table", f"document.querySelector('#demos-table tr[data-id=\"{demo_id}\"]')")
        assert js("document.getElementById('learn-demo').value") == demo_id
        shot("uploaded")

        # Learn.
        type_into("learn-name", "xyz")
        type_into("learn-basis", "50")
        type_into("learn-k", "100")
        type_into("learn-alpha", "2")
        click("learn-btn")
        learn_msg = until("the learn", f"{text('learn-msg')}.startsWith('learned xyz v1') && {text('learn-msg')}", 120)
        until("the skill plot",
              "!document.getElementById('plot').hidden && document.getElementById('plot-img').naturalWidth > 0")
        assert js("document.getElementById('exec-skill').value") == "xyz"
        skills_row = js("document.querySelector('#skills-table tr[data-skill=\"xyz\"]').textContent")
        shot("learned")

        # Execute: tau auto, from the current pose.
        click("exec-btn")
        until("the execution to run", "document.getElementById('exec-progress').value > 0.2", 120)
        shot("executing")
        until("the execution to succeed", f"{text('exec-state')} === 'succeeded'", 120)
        first = js(text("exec-id"))
        pct = js(text("exec-pct"))
        progress = js("document.getElementById('exec-progress').value")
        until("the report", "!document.getElementById('report').hidden")
        report = js(text("report"))
        points = {
            view: js(f"(document.querySelector('#{view} polyline.right:not(.ref)') || {{getAttribute: () => ''}})"
                     ".getAttribute('points').split(' ').length")
            for view in ["path-top", "path-side"]
        }
        js("document.getElementById('exec').scrollIntoView()")
        shot("report")

        # A second execution, cancelled while it runs.
        click("exec-btn")
        until("the second execution to run",
              f"{text('exec-id')} !== '{first}' && {text('exec-state')} === 'running'"
              " && document.getElementById('exec-progress').value > 0.05", 120)
        second = js(text("exec-id"))
        click("exec-cancel")
        until("the cancel", f"{text('exec-state')} === 'cancelled'", 120)
        cancel_disabled = js("document.getElementById('exec-cancel').disabled")
        until("the stop in the cancelled execution's report",
              f"{text('report')}.includes('How the arms stopped')", 120)
        stop_report = js(text("report"))
        listed = js(text("exec-list"))
        shot("cancelled")
        js("window.scrollTo(0, 0)")
        shot("overview")

        page_errors = js("window.__dqdmp.errors")
        console = [e for e in d.get_log("browser") if e.get("level") == "SEVERE"]
    finally:
        d.quit()

    print(json.dumps({
        "demonstration": demo_id, "upload_msg": upload_msg, "learn_msg": learn_msg,
        "skills_row": skills_row, "first": first, "pct": pct, "progress": progress,
        "report": report, "points": points, "second": second, "cancel_disabled": cancel_disabled,
        "stop_report": stop_report,
        "listed": listed, "page_errors": page_errors, "console_errors": console, "shots": shots,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
