#!/usr/bin/env python3
"""Checks `headway dsp ellip` / `ellipord` against scipy.signal (python3-scipy).

Magnitude responses are compared on a frequency grid wherever scipy's
response is above -120 dB (below that both are numerical noise)."""
import json
import subprocess
import sys

try:
    import numpy as np
    from scipy import signal
except ImportError:
    print("SKIP: python3-scipy not installed")
    sys.exit(77)

headway = sys.argv[1]
failures = 0


def run(*args):
    return subprocess.run([headway, "dsp", *map(str, args)], check=True, capture_output=True,
                          text=True).stdout


for step_hz in (1.5, 1.8, 2.0, 2.2):
    for fs in (50.0, 100.0, 200.0):
        lo, hi, slo, shi = step_hz / 2, step_hz, step_hz / 4, 1.25 * step_hz
        ours = int(run("ellipord", "--pass", lo, hi, "--stop", slo, shi, "--rp", 3, "--rs", 80,
                       "--fs", fs))
        n, _ = signal.ellipord([lo, hi], [slo, shi], 3, 80, fs=fs)
        if ours != 2 * n:
            print(f"FAIL ellipord step={step_hz} fs={fs}: ours {ours}, scipy {2 * n}")
            failures += 1
        for order, rp, rs in ((12, 3, 80), (8, 1, 60), (4, 0.5, 40), (12, 0.1, 100)):
            sos = np.array(json.loads(run("ellip", "--order", order, "--rp", rp, "--rs", rs,
                                          "--band", lo, hi, "--fs", fs, "--json"))["sos"])
            ref = signal.ellip(order // 2, rp, rs, [lo, hi], "bandpass", fs=fs, output="sos")
            f = np.linspace(0.01, fs / 2 * 0.99, 2000)
            _, h = signal.sosfreqz(sos, worN=f, fs=fs)
            _, hr = signal.sosfreqz(ref, worN=f, fs=fs)
            db, dbr = 20 * np.log10(np.abs(h) + 1e-300), 20 * np.log10(np.abs(hr) + 1e-300)
            mask = dbr > -120
            err = np.max(np.abs(db[mask] - dbr[mask]))
            if err > 0.05:
                print(f"FAIL ellip order={order} rp={rp} rs={rs} step={step_hz} fs={fs}: "
                      f"max |dB difference| {err:.4f}")
                failures += 1
print("dsp_scipy_test:", "FAILED" if failures else "all designs match scipy", f"({failures} failures)")
sys.exit(1 if failures else 0)
