#!/usr/bin/env python3
"""Holds PAGES live map pages open in one headless chromium (Debian's
chromium through chromium-driver and python3-selenium) for SECONDS, then
prints how long each session's move took from its ack to its dot drawn, over
every page (scripts/live-map-cost.sh; the same machine's clock).

usage: live-map-pages.py URL PAGES SECONDS
"""
import sys
import time

import headless_chromium  # beside this script


def main():
    url, pages, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    driver = headless_chromium.start()
    try:
        handles = []
        for i in range(pages):
            if i:
                driver.switch_to.new_window("tab")
            driver.get(url)
            handles.append(driver.current_window_handle)
        time.sleep(seconds)
        lat = []
        for h in handles:
            driver.switch_to.window(h)
            lat += driver.execute_script("return ackToDotMs")
        lat.sort()
        if lat:
            print("ack_to_dot_ms median %d p95 %d moves %d" %
                  (lat[len(lat) // 2], lat[min(len(lat) - 1, len(lat) * 95 // 100)], len(lat)))
        else:
            print("ack_to_dot_ms none")
    finally:
        driver.quit()


if __name__ == "__main__":
    main()
