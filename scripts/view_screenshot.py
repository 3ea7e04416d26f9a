"""The README's screenshot of ``tomd view`` (docs/tomd-view.png), made again.

``tomd synth`` writes one 3 s sequence (320x180), ``tomd view --serve`` serves
it on loopback, and Debian's headless Chromium (``scripts/browser.sh``
installs it; selenium drives it, as the leaderboard's browser tests do) opens
the web viewer and saves the page once the recording has loaded (software
rendering: it takes a minute). Nothing leaves the machine.

    python scripts/view_screenshot.py [--out docs/tomd-view.png] [--wait 90]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOMD = [sys.executable, "-m", "model_zoo.cli"]


def _serve(bag: Path, port: int) -> tuple[subprocess.Popen[str], str]:
    cmd = [*TOMD, "view", str(bag), "--serve", "--port", str(port), "--quiet"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}  # the address is printed before it waits
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        print(line.rstrip())
        found = re.search(r"(http://127\.0\.0\.1:\S+)", line)
        if found:
            return proc, found.group(1)
    raise SystemExit(f"tomd view ended without serving (exit {proc.wait()})")


def _shoot(url: str, out: Path, wait_s: float, profile: Path) -> None:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--enable-unsafe-swiftshader",
        f"--user-data-dir={profile}",
        "--window-size=1600,900",  # a 1600x757 page below the window's bars
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
    try:
        driver.get(url)
        time.sleep(wait_s)
        driver.save_screenshot(str(out))
    finally:
        driver.quit()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "tomd-view.png")
    p.add_argument("--wait", type=float, default=90.0, help="seconds to let the viewer load")
    p.add_argument("--port", type=int, default=9877)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        synth = Path(tmp) / "synth"
        synth_cmd = [*TOMD, "synth", str(synth), "--sequences", "1", "--duration", "3"]
        subprocess.run(synth_cmd, check=True)
        bag = next((synth / "bags").glob("*.bag"))
        proc, url = _serve(bag, args.port)
        try:
            _shoot(url, args.out, args.wait, Path(tmp) / "chromium-profile")
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
