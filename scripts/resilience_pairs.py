#!/usr/bin/env python3
"""The resilience section's paired numbers beyond the table (docs/RESULTS.in.md).

Reads an experiment's verdicts and members (docs/results/resilience_N.{verdicts,members}.csv, or
a fresh run's resilience.*) and prints: how many attacked cells W-MSR wins and by how much; the
filter's price in the clean cells per F; and, member by member, each attacked cell with the filter
against the same swarm's clean run with the filter (95% t-intervals, uncorrected).

    python3 scripts/resilience_pairs.py docs/results/resilience_16
"""

import csv
import math
import re
import statistics
import sys

# Student's t, 97.5% quantile, by degrees of freedom (ensembles of 20 members; 10 for a smoke run).
T975 = {9: 2.262157, 19: 2.093024}


def percent(v):
    """A verdict's mean difference as a percentage of its reference mean."""
    return float(v["mean_difference"]) / float(v["reference_mean"]) * 100


def counts(rows):
    return {k: sum(1 for v in rows if v["verdict"] == k) for k in sorted({v["verdict"] for v in rows})}


def main(base):
    verdicts = list(csv.DictReader(open(base + ".verdicts.csv")))
    attacked = [v for v in verdicts if "insider_" in v["where"]]
    clean = [v for v in verdicts if v["where"].endswith(", none")]
    print(f"attacked cells: {len(attacked)}, verdicts {counts(attacked)}")
    gains = sorted((-percent(v), v["where"]) for v in attacked)
    print(f"W-MSR lower by {gains[0][0]:.0f}% ({gains[0][1]}) to {gains[-1][0]:.0f}% ({gains[-1][1]})")
    print(f"clean cells: {len(clean)}, verdicts {counts(clean)}")
    price = {}
    for v in clean:
        price.setdefault(re.search(r"F = (\d+)", v["where"]).group(1), []).append(percent(v))
    for f in sorted(price):
        print(f"  F = {f}: the filter's clean price {min(price[f]):.0f}% to {max(price[f]):.0f}%")

    spread = {}
    for r in csv.DictReader(open(base + ".members.csv")):
        if r["metric"].startswith("final spread"):
            spread.setdefault(r["case"], {})[int(r["member"])] = float(r["value"])
    higher = lower = undecided = 0
    cells = []
    for case in sorted(spread):
        if "insider_" not in case or not case.endswith("-wmsr"):
            continue
        reference = re.sub(r"insider_\w+?-wmsr$", "clean-wmsr", case)
        d = [spread[case][k] - spread[reference][k] for k in sorted(spread[case])]
        mean = statistics.mean(d)
        half = T975[len(d) - 1] * statistics.stdev(d) / math.sqrt(len(d))
        if mean - half > 0:
            higher += 1
        elif mean + half < 0:
            lower += 1
        else:
            undecided += 1
        ref_mean = statistics.mean(spread[reference].values())
        cells.append((mean / ref_mean * 100, mean, mean - half, mean + half, case))
    cells.sort()
    print(f"attacked against clean, both with the filter: higher {higher}, lower {lower}, undecided {undecided}")
    for c in [cells[0], max(cells, key=lambda c: c[1])]:
        print("  %+.0f%%: %+.4f [%+.4f, %+.4f] m, %s" % c)


if __name__ == "__main__":
    main(sys.argv[1])
