"""Offline robustness and streaming from Python: pastel beside rtamt and SENTIL, side by side.

    pip install ./pastel-py rtamt==0.4.10 sentil==0.3.1
    python pastel-py/bench/compare.py [--n 100000] [--repeats 3]

The same specs on the same samples (two channels, x and y) in each library's own syntax:
- offline: ρ(φ, t) for every t from the whole trace (pastel `Formula.robustness`, rtamt's
  offline discrete-time `evaluate`, SENTIL's `Formula.robustness_signal`);
- streaming, one call per sample from a Python loop (pastel `Monitor.push`, rtamt's online
  `update` of the pastified spec, SENTIL's `OnlineMonitor.update_packed`), each fed the
  per-sample values in the form it takes, built before the clock starts;
- streaming in one call over the whole trace (pastel `Monitor.push_many`, SENTIL's
  `OnlineMonitor.run`; rtamt has none).

Each time is the best of `--repeats` runs, divided by the samples: time per sample. Before it
times anything, the script checks that the three give the same floats on every value where
ρ(φ, t) is defined (rtamt and SENTIL also give values past the end of the trace, on shortened
windows; those are not compared), and that the streamed values are the offline ones; it stops
if they are not.
"""

import argparse
import math
import platform
import time

import numpy as np
import rtamt
import sentil

import pastel

# The paper's boxes (scenarios/paper.toml): x0, x1, y0, y1.
BOXES = {"R1": (1, 3, 7, 9), "R2": (7, 9, 7, 9), "R3": (7, 9, 1, 3), "O1": (4, 6, 4, 6)}


def box(name, dialect):
    x0, x1, y0, y1 = BOXES[name]
    if dialect == "pastel":
        return f"(x >= {x0} & x <= {x1} & y >= {y0} & y <= {y1})"
    conj = " and " if dialect == "rtamt" else " & "
    return "(" + conj.join(f"({c})" for c in
                            (f"x >= {x0}", f"x <= {x1}", f"y >= {y0}", f"y <= {y1}")) + ")"


def specs():
    """(name, pastel, rtamt, sentil) for each measured spec."""
    b = {d: {k: box(k, d) for k in BOXES} for d in ("pastel", "rtamt", "sentil")}
    p, r, s = b["pastel"], b["rtamt"], b["sentil"]
    return [
        ("reach F[0,10]",
         "F[0,10] (x >= 5.5 & y <= 4)",
         "eventually[0:10]((x >= 5.5) and (y <= 4))",
         "eventually[0, 10] ((x >= 5.5) & (y <= 4))"),
        ("always G[0,200]",
         "G[0,200] x > 0.5",
         "always[0:200](x > 0.5)",
         "always[0, 200] (x > 0.5)"),
        ("until U[0,20]",
         "(x > 2) U[0,20] (y > 8)",
         "(x > 2) until[0:20] (y > 8)",
         "(x > 2) U[0, 20] (y > 8)"),
        ("paper φ1 (reach-avoid)",
         f"(F[0,10] {p['R1']} | F[10,20] {p['R2']}) & F[20,30] {p['R3']} & G[0,30] !{p['O1']}",
         f"((eventually[0:10]{r['R1']}) or (eventually[10:20]{r['R2']})) and "
         f"(eventually[20:30]{r['R3']}) and (always[0:30](not {r['O1']}))",
         f"((eventually[0, 10] {s['R1']}) | (eventually[10, 20] {s['R2']})) & "
         f"(eventually[20, 30] {s['R3']}) & (always[0, 30] !{s['O1']})"),
        ("paper φ3 (sequence)",
         f"F[0,15] ({p['R1']} & F[0,15] {p['R2']})",
         f"eventually[0:15]({r['R1']} and (eventually[0:15]{r['R2']}))",
         f"eventually[0, 15] ({s['R1']} & (eventually[0, 15] {s['R2']}))"),
    ]


def signal(n):
    """Two channels that wander over the paper's 10 × 10 workspace, seeded."""
    rng = np.random.default_rng(0)
    t = np.arange(n, dtype=np.float64)
    x = 5 + 4.5 * np.sin(0.021 * t) + 0.4 * rng.standard_normal(n)
    y = 5 + 4.5 * np.cos(0.013 * t) + 0.4 * rng.standard_normal(n)
    return t, x, y


def best(repeats, run):
    """The fastest of `repeats` timed calls of `run`, in seconds, and its last result."""
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = run()
        times.append(time.perf_counter() - start)
    return min(times), out


def rtamt_spec(text, online):
    spec = (rtamt.StlDiscreteTimeOnlineSpecification() if online
            else rtamt.StlDiscreteTimeOfflineSpecification())
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = text
    spec.parse()
    if online:
        spec.pastify()
    return spec


def measure(name, texts, data, repeats):
    t, x, y = data
    n = len(t)
    samples = np.ascontiguousarray(np.stack([x, y], axis=1))
    phi = pastel.parse(texts[0], ["x", "y"])
    defined = n - phi.horizon

    # Offline, and the values checked against each other.
    ours = phi.robustness(samples)
    spec = rtamt_spec(texts[1], online=False)
    dataset = {"time": t.tolist(), "x": x.tolist(), "y": y.tolist()}
    formula = sentil.Formula.parse(texts[2])
    trace = sentil.Trace(t, {"x": x, "y": y})
    theirs = {
        "rtamt": np.array([v for _, v in spec.evaluate(dataset)], dtype=np.float64),
        "sentil": np.asarray(formula.robustness_signal(trace), dtype=np.float64),
    }
    for lib, values in theirs.items():
        if not np.array_equal(values[:defined], ours):
            gap = np.max(np.abs(values[:defined] - ours))
            raise SystemExit(f"{name}: {lib} disagrees with pastel by up to {gap}")

    row = {"spec": name, "horizon": phi.horizon}
    row["offline"] = {
        "pastel": best(repeats, lambda: phi.robustness(samples))[0],
        "rtamt": best(repeats, lambda: spec.evaluate(dataset))[0],
        "sentil": best(repeats, lambda: formula.robustness_signal(trace))[0],
    }

    # Streaming, one Python call per sample.
    rows = samples.tolist()
    monitor = pastel.Monitor(phi)

    def ours_push():
        monitor.reset()
        push = monitor.push
        for sample in rows:
            push(sample)
        return monitor.bounds

    online = rtamt_spec(texts[1], online=True)
    pairs = [[("x", a), ("y", b)] for a, b in rows]

    def rtamt_push():
        # A fresh spec per run: rtamt has no reset of its online state.
        spec = rtamt_spec(texts[1], online=True)
        update = spec.update
        out = None
        for i, inputs in enumerate(pairs):
            out = update(i, inputs)
        return out

    sentil_monitor = sentil.OnlineMonitor(texts[2])
    times = t.tolist()

    def sentil_push():
        sentil_monitor.reset()
        update = sentil_monitor.update_packed
        out = None
        for time_, sample in zip(times, rows):
            out = update(time_, sample)
        return out

    # The streamed values agree with the offline ones (checked once, outside the clock).
    monitor.reset()
    streamed = [v.robustness for v in map(monitor.push, rows) if v.time is not None]
    if not np.array_equal(np.array(streamed), ours):
        raise SystemExit(f"{name}: pastel's monitor disagrees with its offline values")
    first = [online.update(i, p) for i, p in enumerate(pairs[: phi.horizon + 50])]
    if not np.array_equal(np.array(first[phi.horizon:], dtype=np.float64), ours[:50]):
        raise SystemExit(f"{name}: rtamt's online values disagree with pastel's")

    row["push"] = {
        "pastel": best(repeats, ours_push)[0],
        "rtamt": best(repeats, rtamt_push)[0],
        "sentil": best(repeats, sentil_push)[0],
    }

    # Streaming in one call.
    def ours_many():
        monitor.reset()
        return monitor.push_many(samples)

    def sentil_run():
        sentil_monitor.reset()
        return sentil_monitor.run(trace)

    row["batch"] = {
        "pastel": best(repeats, ours_many)[0],
        "sentil": best(repeats, sentil_run)[0],
    }
    return {k: ({lib: s / n for lib, s in v.items()} if isinstance(v, dict) else v)
            for k, v in row.items()}


def ns(seconds):
    return f"{seconds * 1e9:,.0f} ns"


def ratio(theirs, ours):
    return f"{theirs / ours:,.1f}×"


def table(results, n, repeats):
    print(f"\n{n:,} samples of 2 channels, best of {repeats}; time per sample, and how many "
          f"times pastel's the others take ({platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}, rtamt 0.4.10, "
          f"sentil {getattr(sentil, '__version__', '?')}, pastel {pastel.__version__})\n")
    print("| spec | mode | pastel | rtamt | SENTIL | rtamt / pastel | SENTIL / pastel |")
    print("|---|---|---|---|---|---|---|")
    modes = [("offline", "offline robustness"), ("push", "streaming, a call per sample"),
             ("batch", "streaming, one call")]
    for r in results:
        for key, label in modes:
            m = r[key]
            rt = m.get("rtamt")
            print(f"| {r['spec']} | {label} | {ns(m['pastel'])} | "
                  f"{ns(rt) if rt is not None else '—'} | {ns(m['sentil'])} | "
                  f"{ratio(rt, m['pastel']) if rt is not None else '—'} | "
                  f"{ratio(m['sentil'], m['pastel'])} |")
    worst_rtamt = min(r[k]["rtamt"] / r[k]["pastel"] for r in results for k in ("offline", "push"))
    worst_sentil = min(r[k]["sentil"] / r[k]["pastel"] for r in results for k, _ in modes)
    print(f"\nleast ratio: rtamt / pastel {worst_rtamt:.1f}×, SENTIL / pastel {worst_sentil:.2f}×")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="samples (default 100000)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs, best kept")
    args = parser.parse_args()
    if args.n < 1000 or args.repeats < 1:
        raise SystemExit("--n at least 1000, --repeats at least 1")
    data = signal(args.n)
    results = []
    for name, *texts in specs():
        results.append(measure(name, texts, data, args.repeats))
        print(f"measured {name}", flush=True)
    table(results, args.n, args.repeats)
    assert all(math.isfinite(r["offline"]["pastel"]) for r in results)


if __name__ == "__main__":
    main()
