"""A recording as a person sees it: ``python -m viz.screenshot FILE.rrd OUT.png``.

Serves the recording with Rerun's own web viewer (``rerun --serve-web``, shipped in rerun-sdk,
offline), opens it in headless Chromium (Debian's ``chromium``, driven by Playwright; WebGL on
the software rasteriser) and saves a screenshot once the viewer's panels fill the page
(``panels_shown``); it fails if they never do. Needs ``apt install chromium`` and the ``viz``
extra (docs/recording.md).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pz.cli import guarded
from pz.config import ConfigError

CHROMIUM_ARGS = ("--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")


def chromium() -> str | None:
    """The Chromium to drive: $CHROMIUM, else chromium on the PATH (None: none)."""
    return os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def panels_shown(png: np.ndarray, grid: int = 4, min_share: float = 0.6) -> bool:
    """Whether a screenshot [H, W, 3] shows the viewer's panels rather than a blank or loading
    page: at least ``min_share`` of a ``grid`` x ``grid`` tiling has content (not one flat
    colour). The loading page is flat but for its logo in the middle tiles."""
    h, w = png.shape[:2]
    tiles = [png[i * h // grid:(i + 1) * h // grid, j * w // grid:(j + 1) * w // grid]
             for i in range(grid) for j in range(grid)]
    busy = sum(float(t.astype(np.float32).std()) > 4.0 for t in tiles)
    return busy >= min_share * grid * grid


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(rrd: Path, out: Path, size=(1600, 1000), timeout_s: float = 90.0, settle_s: float = 60.0) -> Path:
    """Serve ``rrd`` in Rerun's web viewer, open it in headless Chromium, and save ``out`` once
    its panels are shown and the page has settled (at most ``settle_s`` later); a ConfigError
    where a part is missing, RuntimeError if the panels do not show within ``timeout_s``."""
    import cv2

    if not rrd.is_file():
        raise ConfigError(f"{rrd}: no such recording")
    browser = chromium()
    if browser is None:
        raise ConfigError("no Chromium found: apt install chromium (or set CHROMIUM to its path)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as err:
        raise ConfigError("the screenshot needs playwright: pip install -e '.[viz]'") from err
    rerun_cli = shutil.which("rerun", path=os.path.dirname(sys.executable)) or shutil.which("rerun")
    if rerun_cli is None:
        raise ConfigError("no rerun command found: pip install -e '.[viz]'")
    web, grpc = _free_port(), _free_port()
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    server = subprocess.Popen([rerun_cli, "--serve-web", str(rrd), "--bind", "127.0.0.1", "--web-viewer-port",
                               str(web), "--port", str(grpc)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=env, start_new_session=True)  # its own group: the wrapper starts the binary
    url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    try:
        _wait_for_port(web, server)
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=browser, args=list(CHROMIUM_ARGS))
            try:
                page = b.new_page(viewport={"width": size[0], "height": size[1]})
                page.goto(url)
                end, last, shown = time.monotonic() + timeout_s, None, None
                while True:
                    time.sleep(3.0)
                    png = page.screenshot()
                    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
                    now = time.monotonic()
                    if panels_shown(img):
                        shown = now if shown is None else shown
                        # the viewer streams the recording in and follows it to its end: saved once
                        # the page stops changing, or ``settle_s`` after the panels showed
                        settled = last is not None and float(np.abs(last.astype(np.float32) - img).mean()) < 0.5
                        if settled or now - shown > settle_s:
                            out.parent.mkdir(parents=True, exist_ok=True)
                            out.write_bytes(png)
                            return out
                    elif now > end:
                        out.write_bytes(png)
                        raise RuntimeError(f"the viewer's panels did not show within {timeout_s:.0f} s (the last "
                                           f"screenshot is {out})")
                    last = img
            finally:
                b.close()
    finally:
        _stop(server)


def _stop(proc) -> None:
    """Stop the server and what it started (``rerun`` is a wrapper that runs the viewer's binary)."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _wait_for_port(port: int, proc, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"rerun --serve-web stopped (exit {proc.returncode})")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError(f"rerun --serve-web did not listen on port {port} within {timeout_s:.0f} s")


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m viz.screenshot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rrd", type=Path, help="the recording (.rrd)")
    ap.add_argument("out", type=Path, help="the screenshot (.png)")
    ap.add_argument("--size", default="1600x1000", help="the page's size in pixels, WxH (default 1600x1000)")
    ap.add_argument("--timeout", type=float, default=90.0, help="seconds to wait for the panels (default 90)")
    ap.add_argument("--settle", type=float, default=60.0,
                    help="seconds after the panels show to wait for the page to stop changing (default 60)")
    args = ap.parse_args(argv)
    try:
        size = tuple(int(v) for v in args.size.lower().split("x"))
        assert len(size) == 2 and min(size) > 0
    except (ValueError, AssertionError):
        raise ConfigError(f"--size wants WxH, e.g. 1600x1000, got {args.size!r}") from None
    print(f"wrote {screenshot(args.rrd, args.out, size, args.timeout, args.settle)}")
    return 0


def main(argv=None) -> int:
    return guarded(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
