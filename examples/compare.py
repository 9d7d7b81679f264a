#!/usr/bin/env python3
"""The papers' whole experiment over REST: every strategy, N runs each, averaged.

Standard library only. Queues one comparison trial on a running console, follows its progress,
and prints the paper-style table (RMS and max error per axis and error source, and the
improvement over single-loop).

    python3 examples/compare.py --url http://127.0.0.1:8080 --token TOKEN \\
        --trajectory bicycle8 --repeats 5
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
    print(f"\nsamples: {a.url}/api/trials/{tid}/samples.csv")


if __name__ == "__main__":
    main()
