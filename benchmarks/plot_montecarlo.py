"""Plot the per-seed results of ``bench_montecarlo.py --json`` (the 2-D Monte Carlo).

    .venv/bin/python benchmarks/bench_montecarlo.py --seeds 100:150 --json mc.json
    .venv/bin/python benchmarks/plot_montecarlo.py mc.json [more.json ...] --out mc.png

Left: each configuration's ATE over the seed's limit (the batch optimum with the true association and no false
alarms, started at the truth), seeds sorted per curve, with the targets 1.2x (gtsam) and 2x (EKF) and odometry
alone. Right: ATE against the limit seed by seed, log-log, with the same lines. The title gives each curve's
mean ATE over the mean limit, the figure of the README's tables. Several JSON files are joined by seed (the
same seeds; a configuration in two files is taken from the last).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

NOT_CONFIGS = {"seed", "odometry", "limit"}


def load_rows(paths):
    """Per-seed rows of the JSON files, joined by seed; returns (rows sorted by seed, configuration keys)."""
    by_seed = {}
    for p in paths:
        data = json.loads(Path(p).read_text())
        rows = data.get("rows") if isinstance(data, dict) else None
        if not isinstance(rows, list) or not rows or "seed" not in rows[0]:
            raise ValueError(f"{p}: expected the {{'rows': [per-seed rows], ...}} that bench_montecarlo.py --json "
                             f"writes")
        for r in rows:
            by_seed.setdefault(r["seed"], {}).update(r)
    rows = [by_seed[s] for s in sorted(by_seed)]
    keys = [k for k in rows[0] if k not in NOT_CONFIGS and not k.startswith("nees_")
            and not k.endswith(("_s", "_landmarks"))]
    missing = [k for k in keys if any(k not in r for r in rows)]
    if missing:
        raise ValueError(f"configurations missing on some seeds: {missing} (join files of the same seeds)")
    return rows, keys


def plot(rows, keys, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    limit = np.array([r["limit"] for r in rows])
    odo = np.array([r["odometry"] for r in rows])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5.5), dpi=100)
    n = len(rows)
    frac = (np.arange(n) + 0.5) / n
    series = [("odometry", odo)] + [(k, np.array([r[k] for r in rows])) for k in keys]
    for name, ate in series:
        style = dict(color="tab:gray", ls="--") if name == "odometry" else {}
        label = f"{name.replace('_', '/')}: {ate.mean() / limit.mean():.2f}x"
        ax.plot(np.sort(ate / limit), frac, label=label, **style)
        ax2.scatter(limit, ate, s=12, label=name.replace("_", "/"), **({"color": "tab:gray", "marker": "+"}
                                                                          if name == "odometry" else {}))
    for x, lab in ((1.2, "1.2x (gtsam target)"), (2.0, "2x (EKF target)")):
        ax.axvline(x, color="black", lw=0.7, ls=":")
        ax.text(x, 0.02, lab, rotation=90, fontsize=7, va="bottom", ha="right")
    ax.set_xscale("log")
    ax.set_xlabel("ATE / limit, per seed")
    ax.set_ylabel("fraction of seeds")
    ax.set_title(f"{n} seeds {rows[0]['seed']}..{rows[-1]['seed']}; legend: mean ATE / mean limit", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    lo, hi = 0.8 * min(limit.min(), min(a.min() for _, a in series)), 1.2 * max(a.max() for _, a in series)
    g = np.array([lo, hi])
    ax2.plot(g, g, color="black", lw=0.7)
    ax2.plot(g, 1.2 * g, color="black", lw=0.7, ls=":")
    ax2.plot(g, 2.0 * g, color="black", lw=0.7, ls="-.")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("limit ATE (m)")
    ax2.set_ylabel("ATE (m)")
    ax2.set_title("per seed (lines: 1x, 1.2x, 2x the limit)", fontsize=9)
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", nargs="+", help="bench_montecarlo.py --json files (the same seeds)")
    ap.add_argument("--out", required=True, help="the PNG to write")
    a = ap.parse_args(argv)
    rows, keys = load_rows(a.json)
    print(f"wrote {plot(rows, keys, a.out)} ({len(rows)} seeds, {len(keys)} configurations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
