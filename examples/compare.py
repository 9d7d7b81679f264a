#!/usr/bin/env python3
"""The papers' whole experiment over REST: every strategy, N runs each, averaged.

Queues one comparison trial on a running console, follows its progress, and prints the
paper-style table (RMS and max error per axis and error source, and the improvement over
single-loop) from the trial's typed JSON: standard library only.

With --plot FILE.svg it also reads the trial's samples.parquet with pandas (pip install pandas
pyarrow) and draws one repeat of every strategy: desired vs true pose and the error, per axis.

    python3 examples/compare.py --url http://127.0.0.1:8080 --token TOKEN \\
        --trajectory bicycle8 --repeats 5 --plot bicycle8.svg
"""

import argparse
import json
import sys
import time
import urllib.error
import urllib.request


def call(url, method="GET", body=None, token=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    if body is not None:
        req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", "Bearer " + token)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())
    except urllib.error.HTTPError as e:
        err = json.loads(e.read() or b"{}").get("error", {})
        sys.exit(f"{method} {url}: {e.code} {err.get('code')}: {err.get('message')}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--url", default="http://127.0.0.1:8080")
    p.add_argument("--token", default=None, help="the operator token, if the console has one")
    p.add_argument("--trajectory", default=None, help="trajectory name or spec (default: the rig's paper trajectory)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds to wait for the result")
    p.add_argument("--plot", default=None, help="also draw one repeat from samples.parquet into this SVG (needs pandas, pyarrow)")
    p.add_argument("--repeat", type=int, default=0, help="the repeat to plot (0-based)")
    a = p.parse_args()

    body = {"repeats": a.repeats, "seed": a.seed}
    if a.trajectory:
        body["trajectory"] = a.trajectory
    trial = call(a.url + "/api/trials", "POST", body, a.token)
    tid = trial["id"]
    print(f"trial {tid} queued: {trial['request']['strategies']} x {a.repeats} on {trial['request']['trajectory']}",
          file=sys.stderr)
    t0 = time.time()
    while True:
        t = call(f"{a.url}/api/trials/{tid}")
        if t["state"] in ("done", "failed", "aborted"):
            break
        if time.time() - t0 > a.timeout:
            sys.exit(f"trial {tid} did not finish in {a.timeout} s")
        print(f"\r{t['state']} {100 * t['progress']:5.1f} %", end="", file=sys.stderr)
        time.sleep(0.5)
    print(file=sys.stderr)
    if t["state"] != "done":
        sys.exit(f"trial {tid} {t['state']}: {t.get('error')}")

    r = t["result"]
    print(f"rig {r['rig']} | trajectory {r['trajectory']} | {r['repeats']} runs per strategy, averaged | seed {r['seed']}")
    strategies = list(r["strategies"])
    order = [s for s in ("single", "dual", "double-dual") if s in strategies]
    first = r["strategies"][order[0]]["metrics"]
    for source, axes in first.items():
        print(f"\n{source}")
        names = list(axes)
        print(f"{'':14}" + "".join(f"{'RMS ' + n:>18}" for n in names) + "".join(f"{'max ' + n:>18}" for n in names))
        for s in order:
            m = r["strategies"][s]["metrics"][source]
            print(f"{s:14}" + "".join(f"{m[n]['rms']:18.3f}" for n in names) + "".join(f"{m[n]['max']:18.3f}" for n in names))
        for s in order[1:]:
            imp = r["strategies"][s]["improvement_pct"][source]
            print(f"{s + ' %':14}" + "".join(f"{imp[n]['rms']:17.0f}%" for n in names) + "".join(f"{imp[n]['max']:17.0f}%" for n in names))
    print(f"\nsamples: {a.url}/api/trials/{tid}/samples.parquet (and samples.csv)")
    if a.plot:
        plot(a.url, tid, a.repeat, a.plot, a.token)


def plot(url, tid, repeat, path, token=None):
    """One repeat of every strategy from samples.parquet: desired vs true, and the error."""
    import io

    import pandas as pd  # only this path needs pandas (and pyarrow)

    req = urllib.request.Request(f"{url}/api/trials/{tid}/samples.parquet")
    if token:
        req.add_header("Authorization", "Bearer " + token)
    with urllib.request.urlopen(req, timeout=300) as r:
        df = pd.read_parquet(io.BytesIO(r.read()))
    df = df[df["repeat"] == repeat]
    rig = call(f"{url}/api/rig", token=token)
    axes = [(ax["name"], ax["unit"]) for ax in rig["axes"]]
    strategies = list(dict.fromkeys(df["strategy"]))
    colours = ["#1f77b4", "#d62728", "#2ca02c"]
    w, h, pad = 900, 220, 50
    panels = []
    for k, (name, unit) in enumerate(axes):
        base = name.rsplit("_", 1)[0]
        d, true = f"{base}_d_{unit}", f"{base}_true_{unit}"
        if d not in df or true not in df:
            continue
        rows = []
        for i, s in enumerate(strategies):
            one = df[df["strategy"] == s]
            if i == 0:
                rows.append((one["t_s"], one[d], "#000", f"{base} desired"))
            rows.append((one["t_s"], one[true] - one[d], colours[i % 3], f"{s} error"))
        panels.append((f"{base} desired, {unit}", rows[:1]))
        panels.append((f"{base} error (true - desired), {unit}", rows[1:]))
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h * len(panels)}" '
           f'font-family="sans-serif" font-size="12">']
    for p_i, (title, rows) in enumerate(panels):
        y0 = p_i * h
        t_all = pd.concat([r[0] for r in rows])
        v_all = pd.concat([r[1] for r in rows]).dropna()
        t_lo, t_hi = float(t_all.min()), float(t_all.max())
        v_lo, v_hi = float(v_all.min()), float(v_all.max())
        if v_hi <= v_lo:
            v_hi = v_lo + 1.0
        x = lambda t: pad + (t - t_lo) / max(t_hi - t_lo, 1e-9) * (w - 2 * pad)
        y = lambda v: y0 + h - pad - (v - v_lo) / (v_hi - v_lo) * (h - 2 * pad)
        out.append(f'<text x="{pad}" y="{y0 + 20}">{title}; repeat {repeat}; time, s</text>')
        out.append(f'<text x="4" y="{y0 + pad + 4}">{v_hi:.3g}</text>'
                   f'<text x="4" y="{y0 + h - pad + 4}">{v_lo:.3g}</text>'
                   f'<text x="{pad}" y="{y0 + h - pad + 16}">{t_lo:.3g}</text>'
                   f'<text x="{w - pad - 20}" y="{y0 + h - pad + 16}">{t_hi:.3g} s</text>')
        for j, (t, v, colour, label) in enumerate(rows):
            step = max(1, len(t) // 2000)
            pts = " ".join(f"{x(a):.1f},{y(b):.1f}" for a, b in zip(t[::step], v[::step]) if b == b)
            out.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1" points="{pts}"/>')
            out.append(f'<text x="{w - 200}" y="{y0 + 20 + 14 * j}" fill="{colour}">{label}</text>')
    out.append("</svg>")
    with open(path, "w") as f:
        f.write("\n".join(out))
    print(f"plot of repeat {repeat}: {path} ({len(df)} samples, {', '.join(strategies)})")


if __name__ == "__main__":
    main()
