#!/usr/bin/env python3
"""The live map on the scaled deployment (container scenario 11): each
replica's page, in a real browser (Debian's chromium, headless, through
chromium-driver and python3-selenium), shows that replica's sessions and says
which replica it is; together the replicas show every walk, each once.

usage: live_map_replicas.py TOKEN SESSION_IDS REPLICA=PORT...
  SESSION_IDS: comma-separated ids that are walking through the balancer
"""
import json
import os
import sys
import time
import urllib.request

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
import headless_chromium  # noqa: E402


def fail(msg):
    print("FAIL: " + msg)
    sys.exit(1)


def sessions(port, token):
    req = urllib.request.Request("http://127.0.0.1:%s/api/sessions" % port,
                                 headers={"Authorization": "Bearer " + token})
    return json.loads(urllib.request.urlopen(req, timeout=5).read())


def main():
    token, wanted = sys.argv[1], set(sys.argv[2].split(","))
    replicas = [a.split("=", 1) for a in sys.argv[3:]]
    driver = headless_chromium.start()
    seen = {}  # session id -> replica
    try:
        for name, port in replicas:
            doc = sessions(port, token)
            if doc["replica"] != name:
                fail("replica %s calls itself %r" % (name, doc["replica"]))
            held = {s["id"] for s in doc["sessions"] if s["streaming"]}
            driver.get("http://127.0.0.1:%s/?token=%s" % (port, token))
            t0 = time.time()
            shown = None
            while time.time() - t0 < 20:
                shown = driver.execute_script(
                    "return [document.getElementById('replica').textContent,"
                    " sessions.filter(s => s.streaming).map(s => s.id)]")
                if shown[0] and set(shown[1]) >= held:
                    break
                time.sleep(0.2)
            if shown[0] != "replica " + name:
                fail("the page on %s says %r" % (name, shown[0]))
            # What the page shows is the replica's own: nothing of another's.
            for sid in shown[1]:
                if sid in seen:
                    fail("%s is on both %s and %s" % (sid, seen[sid], name))
                seen[sid] = name
            if not set(shown[1]) >= held:
                fail("the page on %s shows %s, the replica holds %s" % (name, shown[1], held))
    finally:
        driver.quit()
    if set(seen) != wanted:
        fail("the replicas' pages show %s, walking: %s" % (sorted(seen), sorted(wanted)))
    per = {name: sum(1 for r in seen.values() if r == name) for name, _ in replicas}
    print("%d walks on %d replicas' pages, each on one (%s); every page names its replica"
          % (len(seen), len(replicas), ", ".join("%s %d" % kv for kv in per.items())))


if __name__ == "__main__":
    main()
