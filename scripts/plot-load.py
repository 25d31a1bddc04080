#!/usr/bin/env python3
"""Plots scripts/load-sweep.sh's CSV as an SVG: users vs server CPU (left) and
users vs p99 batch->ack (right), one line per pipeline. No dependencies.

Usage: scripts/plot-load.py sweep.csv docs/load.svg
"""
import csv
import math
import sys


def panel(rows, key, x0, title, unit, log_y):
    w, h, pad = 360, 260, 50
    xs = [int(r["users"]) for r in rows]
    ys = [float(r[key]) for r in rows if not math.isnan(float(r[key]))]
    xmax = max(xs) * 1.05
    tr = (lambda v: math.log10(max(v, 0.1))) if log_y else (lambda v: v)
    ylo, yhi = (tr(min(ys)) - 0.2, tr(max(ys)) + 0.2) if log_y else (0, max(ys) * 1.1)
    px = lambda v: x0 + pad + v / xmax * (w - pad - 10)
    py = lambda v: 20 + (h - pad) * (1 - (tr(v) - ylo) / (yhi - ylo))
    out = [f'<text x="{x0 + w / 2}" y="14" text-anchor="middle" font-size="13">{title}</text>',
           f'<rect x="{x0 + pad}" y="20" width="{w - pad - 10}" height="{h - pad}" fill="none" stroke="#888"/>',
           f'<text x="{x0 + w / 2}" y="{h + 5}" text-anchor="middle" font-size="11">users</text>',
           f'<text x="{x0 + 12}" y="{20 + (h - pad) / 2}" font-size="11" transform="rotate(-90 {x0 + 12} {20 + (h - pad) / 2})" text-anchor="middle">{unit}</text>']
    for x in sorted(set(xs)):
        out.append(f'<text x="{px(x)}" y="{h - pad + 34}" text-anchor="middle" font-size="10">{x}</text>')
    ticks = [10 ** k for k in range(-1, 5) if ylo <= k <= yhi] if log_y else \
        [yhi * k / 4 for k in range(5)]
    for t in ticks:
        y = 20 + (h - pad) * (1 - ((math.log10(t) if log_y else t) - ylo) / (yhi - ylo))
        out.append(f'<text x="{x0 + pad - 4}" y="{y + 3}" text-anchor="end" font-size="10">{t:g}</text>')
    for name, colour in (("full", "#c0392b"), ("null", "#2471a3")):
        pts = [(int(r["users"]), float(r[key])) for r in rows if r["pipeline"] == name]
        pts = [p for p in pts if not math.isnan(p[1])]
        if not pts:
            continue
        path = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in sorted(pts))
        out.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"/>')
        for x, y in pts:
            out.append(f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="3" fill="{colour}"/>')
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    rows = list(csv.DictReader(open(sys.argv[1])))
    if not rows:
        sys.exit(f"{sys.argv[1]}: no rows")
    body = panel(rows, "server_cores", 0, "server CPU", "cores", False)
    body += panel(rows, "p99_ms", 380, "p99 batch -> ack", "ms (log)", True)
    body += ['<text x="60" y="300" font-size="11" fill="#c0392b">full pipeline (500-particle MPF)</text>',
             '<text x="300" y="300" font-size="11" fill="#2471a3">--pipeline=null (transport only)</text>']
    svg = ['<svg xmlns="http://www.w3.org/2000/svg" width="740" height="310" font-family="sans-serif">',
           '<rect width="740" height="310" fill="white"/>'] + body + ["</svg>"]
    open(sys.argv[2], "w").write("\n".join(svg) + "\n")


if __name__ == "__main__":
    main()
