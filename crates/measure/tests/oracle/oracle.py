"""Independent reference values for the measure crate's statistics.

Reads one JSON document on stdin:
  {"fisher": [[a, b, c, d], ...],
   "spearman": [[[x...], [y...]], ...],
   "km": [{"durations": [...], "events": [0/1, ...]}, ...]}
and writes the same shape with scipy's fisher_exact p (two-sided), scipy's spearmanr rho,
and lifelines' KaplanMeierFitter survival function as [[time, S], ...].
"""
import json
import sys

import numpy as np
from lifelines import KaplanMeierFitter
from scipy.stats import fisher_exact, spearmanr


def main():
    req = json.load(sys.stdin)
    out = {"fisher": [], "spearman": [], "km": []}
    for a, b, c, d in req.get("fisher", []):
        out["fisher"].append(float(fisher_exact([[a, b], [c, d]], alternative="two-sided")[1]))
    for x, y in req.get("spearman", []):
        out["spearman"].append(float(spearmanr(np.asarray(x), np.asarray(y)).statistic))
    for case in req.get("km", []):
        kmf = KaplanMeierFitter()
        kmf.fit(np.asarray(case["durations"], dtype=float), np.asarray(case["events"], dtype=bool))
        sf = kmf.survival_function_
        out["km"].append([[float(t), float(s)] for t, s in zip(sf.index, sf.iloc[:, 0])])
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
