#!/usr/bin/env python3
"""The live map page in a real browser (Debian's chromium, headless, driven by
chromium-driver through python3-selenium) against a real headwayd with three
replayed walks streaming.

Checks: a page load without a valid token gets the token form (401); with an
operator token the page shows the map and one dot per session, the dots move
as batches arrive, and a click on a dot shows its details and its particle
cloud, which is pushed anew as the session walks on. Screenshots go to $HEADWAY_ARTIFACTS (default build/artifacts/live-map).

usage: live_map_browser_test.py HEADWAY HEADWAYD
"""
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
import headless_chromium  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def fail(msg):
    print("FAIL: " + msg)
    sys.exit(1)


def wait_for(what, check, timeout_s=30):
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        v = check()
        if v:
            return v
        time.sleep(0.2)
    fail("timed out waiting for " + what)


def main():
    headway, headwayd = sys.argv[1], sys.argv[2]
    artifacts = os.environ.get("HEADWAY_ARTIFACTS", os.path.join(ROOT, "build", "artifacts",
                                                                 "live-map"))
    os.makedirs(artifacts, exist_ok=True)
    tmp = tempfile.mkdtemp()
    procs = []
    driver = None
    try:
        tokens = os.path.join(tmp, "tokens")
        with open(tokens, "w") as f:
            f.write("tok-ops ops operator\ntok-u1 u1\ntok-u2 u2\ntok-u3 u3\n")
        log = open(os.path.join(tmp, "headwayd.log"), "w")
        server = subprocess.Popen([headwayd, "--insecure", "--listen", "127.0.0.1:0",
                                   "--http_listen", "127.0.0.1:0", "--tokens", tokens,
                                   "--stats_interval_s", "0"], stdout=log,
                                  stderr=subprocess.STDOUT)
        procs.append(server)

        def ports():
            text = open(log.name).read()
            g = re.search(r"event=listening .*? port=(\d+)", text)
            h = re.search(r"event=http_listening .*? port=(\d+)", text)
            return (g.group(1), h.group(1)) if g and h else None
        grpc_port, http_port = wait_for("headwayd to listen", ports)
        base = "http://127.0.0.1:" + http_port

        # Three users walking, at twice real time: live for ~45 s.
        for i in (1, 2, 3):
            walk = os.path.join(tmp, "walk%d.hwlog" % i)
            subprocess.run([headway, "sim", "--seed", str(20 + i), "--duration", "90", "--out",
                            walk], check=True, stdout=subprocess.DEVNULL)
            procs.append(subprocess.Popen(
                [headway, "replay", "--server", "127.0.0.1:" + grpc_port, "--insecure",
                 "--token", "tok-u%d" % i, "--log", walk, "--session", "walk-%d" % i,
                 "--speed", "2", "--out", os.path.join(tmp, "t%d.csv" % i)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

        # Without a token: 401 and the form that asks for one.
        try:
            urllib.request.urlopen(base + "/", timeout=5)
            fail("the page loaded without a token")
        except urllib.error.HTTPError as e:
            if e.code != 401:
                fail("no token: expected 401, got %d" % e.code)

        driver = headless_chromium.start()

        driver.get(base + "/?token=wrong")
        if not driver.find_elements(By.CSS_SELECTOR, "form input[name=token]") or \
                driver.find_elements(By.ID, "plan"):
            fail("a wrong token must get the token form, not the map")
        driver.save_screenshot(os.path.join(artifacts, "1-refused.png"))

        driver.get(base + "/?token=tok-ops")
        wait_for("the map image", lambda: driver.execute_script("return image !== null"))
        count = wait_for("three sessions with positions", lambda: driver.execute_script(
            "return sessions.filter(s => s.x_m !== undefined).length === 3"
            " && document.getElementById('count').textContent"))
        if count != "3 on this map":
            fail("expected '3 on this map', got %r" % count)
        # The dots are drawn: the session colour at each session's position.
        # In one script, so that no event redraws the canvas in between.
        pixels = driver.execute_script(
            "const m = maps[mapSelect.value]; return sessions.map(s => {"
            " const [x, y] = toCanvas(m, s.x_m, s.y_m); return [s.id, Array.from("
            "ctx.getImageData(Math.round(x), Math.round(y), 1, 1).data)]; })")
        for sid, rgb in pixels:
            if rgb[2] < 150 or rgb[0] > 120:
                fail("no dot drawn for %s at its position (pixel %s)" % (sid, rgb))
        driver.save_screenshot(os.path.join(artifacts, "2-sessions.png"))
        before = {s["id"]: (s["x_m"], s["y_m"]) for s in driver.execute_script("return sessions")}
        time.sleep(3)
        after = {s["id"]: (s["x_m"], s["y_m"]) for s in driver.execute_script("return sessions")}
        moved = [i for i in before if i in after and before[i] != after[i]]
        if len(moved) < 3:
            fail("the dots did not move as batches arrived (moved: %s)" % moved)
        if driver.execute_script("return location.search") != "?token=tok-ops":
            fail("the page reloaded")

        # A click on a dot: its details and its particle cloud.
        # The dots move (twice real time): aim again until one is hit.
        canvas = driver.find_element(By.ID, "plan")
        for _ in range(20):
            x, y, w, h = driver.execute_script(
                "const s = sessions[0]; const m = maps[mapSelect.value];"
                " const [x, y] = toCanvas(m, s.x_m, s.y_m); return [x, y, plan.width, plan.height]")
            ActionChains(driver).move_to_element_with_offset(
                canvas, int(x - w / 2), int(y - h / 2)).click().perform()
            if driver.execute_script("return selected !== null"):
                break
            time.sleep(0.2)
        picked = driver.execute_script("return selected && selected.id")
        if not picked:
            fail("a click on a dot selected no session")
        wait_for("the details of the clicked session",
                 lambda: picked in driver.find_element(By.ID, "details").text)
        n = wait_for("the particle cloud", lambda: driver.execute_script(
            "return cloud.length > 100 && cloud.length"))
        driver.save_screenshot(os.path.join(artifacts, "3-particles.png"))
        details = driver.find_element(By.ID, "details").text
        for field in ("recoveries", "magnetometer", "last fix"):
            if field not in details:
                fail("the details lack %r: %r" % (field, details))
        # The cloud is pushed while the session is selected: it changes.
        first = driver.execute_script("return JSON.stringify(cloud.slice(0, 20))")
        wait_for("a new particle cloud", lambda: driver.execute_script(
            "return cloud.length > 100 && JSON.stringify(cloud.slice(0, 20))") not in (first, False),
            timeout_s=10)
        lat = sorted(driver.execute_script("return ackToDotMs"))
        if len(lat) < 5:
            fail("no ack-to-dot latencies recorded (%d)" % len(lat))
        print("live_map_browser_test: 3 dots moving, %d particles on click; ack -> dot drawn: "
              "median %d ms, p95 %d ms over %d moves; screenshots in %s"
              % (n, lat[len(lat) // 2], lat[min(len(lat) - 1, len(lat) * 95 // 100)], len(lat),
                 artifacts))
    finally:
        if driver:
            driver.quit()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
