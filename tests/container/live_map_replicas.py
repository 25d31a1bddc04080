#!/usr/bin/env python3
"""The live map on the scaled deployment (container scenario 11): each
replica's page, in a real browser (Debian's chromium, headless, through
chromium-driver and python3-selenium), shows that replica's sessions and says
which replica it is; together the replicas show every walk, each once.

usage: live_map_replicas.py TOKEN WALKS REPLICA=PORT...
  WALKS: comma-separated USER/SESSION_ID of the walks streaming through the
  balancer (sessions of other users, from earlier scenarios, are ignored)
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


def streaming(port, token, users):
    doc = sessions(port, token)
    return doc["replica"], {(s["user"], s["id"]) for s in doc["sessions"]
                            if s["streaming"] and s["user"] in users}


def main():
    token = sys.argv[1]
    wanted = {tuple(w.split("/", 1)) for w in sys.argv[2].split(",")}
    users = {u for u, _ in wanted}
    replicas = [a.split("=", 1) for a in sys.argv[3:]]
    # First every walk open somewhere: the clients start at once but open
    # their sessions over a few seconds.
    t0 = time.time()
    while True:
        held = {}
        for name, port in replicas:
            called, mine = streaming(port, token, users)
            if called != name:
                fail("replica %s calls itself %r" % (name, called))
            held[name] = mine
        if set().union(*held.values()) >= wanted:
            break
        if time.time() - t0 > 30:
            fail("walks not streaming after 30 s: %s" %
                 sorted(wanted - set().union(*held.values())))
        time.sleep(0.2)
    driver = headless_chromium.start()
    seen = {}  # (user, session id) -> replica
    try:
        for name, port in replicas:
            driver.get("http://127.0.0.1:%s/?token=%s" % (port, token))
            t0 = time.time()
            shown = None
            while time.time() - t0 < 20:
                shown = driver.execute_script(
                    "return [document.getElementById('replica').textContent,"
                    " sessions.filter(s => s.streaming).map(s => [s.user, s.id])]")
                if shown[0] and {tuple(k) for k in shown[1]} >= held[name]:
                    break
                time.sleep(0.2)
            if shown[0] != "replica " + name:
                fail("the page on %s says %r" % (name, shown[0]))
            page = {tuple(k) for k in shown[1] if k[0] in users}
            if not page >= held[name]:
                fail("the page on %s shows %s, the replica holds %s"
                     % (name, sorted(page), sorted(held[name])))
            # What the page shows is the replica's own: nothing of another's.
            for key in page:
                if key in seen:
                    fail("%s is on both %s and %s" % ("/".join(key), seen[key], name))
                seen[key] = name
    finally:
        driver.quit()
    if set(seen) != wanted:
        fail("the replicas' pages show %s, walking: %s" % (sorted(seen), sorted(wanted)))
    per = {name: sum(1 for r in seen.values() if r == name) for name, _ in replicas}
    print("%d walks on %d replicas' pages, each on one (%s); every page names its replica"
          % (len(seen), len(replicas), ", ".join("%s %d" % kv for kv in per.items())))


if __name__ == "__main__":
    main()
