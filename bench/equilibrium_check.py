#!/usr/bin/env python3
"""Checks `cdpr-sim equilibrium` against an independent reference: SciPy's SLSQP minimising the
MP height subject to |x - b_i| <= 0.7 for random anchor sets (square-ish, skewed, slack cables).

Usage: python3 bench/equilibrium_check.py [--cases N] [--seed S] [--cdpr-sim PATH]
Needs numpy and scipy (pip install scipy); the project itself does not.
"""

import argparse
import json
import math
import random
import subprocess

import numpy as np
from scipy.optimize import minimize


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--cdpr-sim", default="target/release/cdpr-sim")
    args = ap.parse_args()
    rnd = random.Random(args.seed)
    cases = []
    while len(cases) < args.cases:
        case = []
        for i in range(4):
            a = math.pi / 4 + i * math.pi / 2 + (rnd.random() - 0.5) * 0.9
            r = 0.1 + 0.45 * rnd.random()
            case.append([r * math.cos(a), r * math.sin(a), 0.8 + 0.2 * rnd.random()])
        cases.append(case)
    out = subprocess.run(
        [args.cdpr_sim, "equilibrium"], input=json.dumps(cases), capture_output=True, text=True, check=True
    )
    settled = json.loads(out.stdout)
    errors = []
    slack = 0
    for case, p in zip(cases, settled):
        b = np.array(case)
        cons = [
            {"type": "ineq", "fun": (lambda x, bi=bi: 0.49 - np.sum((x - bi) ** 2)), "jac": (lambda x, bi=bi: -2 * (x - bi))}
            for bi in b
        ]
        res = minimize(
            lambda x: x[2], b.mean(0) - [0, 0, 0.3], jac=lambda x: np.array([0, 0, 1.0]),
            constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500},
        )
        errors.append(float(np.linalg.norm(np.array(p) - res.x)))
        slack += any(np.linalg.norm(res.x - bi) < 0.7 - 1e-3 for bi in b)
    e = np.array(errors)
    print(json.dumps({
        "cases": len(e),
        "cases_with_a_slack_cable": int(slack),
        "max_error_m": float(e.max()),
        "median_error_m": float(np.median(e)),
        "cases_over_1mm": int((e > 1e-3).sum()),
    }, indent=2))


if __name__ == "__main__":
    main()
