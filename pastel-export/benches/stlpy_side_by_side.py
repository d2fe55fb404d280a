"""The paper's specs solved by stlpy + Gurobi (the licence pip ships), from the same initial
states as our committed dataset, for a side-by-side with `cargo bench -p pastel-export --bench
expert`.

    pip install stlpy gurobipy safetensors numpy
    python3 pastel-export/benches/stlpy_side_by_side.py [K]     # K states per spec (default 5)

stlpy's own encoding (M = 1000), its quadratic cost (0.1 |v|^2 + |u|^2), our bounds and
robustness floor (0.25). Prints per spec: whether Gurobi's size-limited licence accepts the
model, its size, and mean solve time.
"""

import sys
import time

import numpy as np
from safetensors.numpy import load_file
from stlpy.benchmarks.common import inside_rectangle_formula, outside_rectangle_formula
from stlpy.solvers import GurobiMICPSolver as GurobiMICP
from stlpy.systems import DoubleIntegrator

R1, R2, R3, O1 = (1, 3, 7, 9), (7, 9, 7, 9), (7, 9, 1, 3), (4, 6, 4, 6)


def boxes():
    inside = lambda b: inside_rectangle_formula(b, 0, 1, 6)
    outside = lambda b: outside_rectangle_formula(b, 0, 1, 6)
    return inside(R1), inside(R2), inside(R3), outside(O1)


def specs():
    r1, r2, r3, not_o1 = boxes()
    phi1 = (r1.eventually(0, 10) | r2.eventually(10, 20)) & r3.eventually(20, 30) & not_o1.always(0, 30)
    phi2 = r1.always(0, 10).eventually(0, 15) & not_o1.always(0, 30)
    phi3 = (r1 & r2.eventually(0, 15)).eventually(0, 15)
    return {"phi1": phi1, "phi2": phi2, "phi3": phi3}


def solve(spec, x0):
    sys_ = DoubleIntegrator(2)
    solver = GurobiMICP(spec, sys_, x0, 30, M=1000, robustness_cost=False, verbose=False)
    solver.AddControlBounds(np.array([-0.5, -0.5]), np.array([0.5, 0.5]))
    solver.AddStateBounds(np.array([0, 0, -1, -1]), np.array([10, 10, 1, 1]))
    solver.AddQuadraticCost(np.diag([0, 0, 0.1, 0.1]), np.eye(2))
    solver.AddRobustnessConstraint(rho_min=0.25)
    solver.model.update()
    size = (solver.model.NumBinVars, solver.model.NumConstrs)
    start = time.perf_counter()
    try:
        x, u, rho, _ = solver.Solve()
    except Exception as e:  # gurobipy.GurobiError: the size-limited licence
        return None, None, size, str(e).split(";")[0]
    return time.perf_counter() - start, rho, size, "accepted"


def main():
    k = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    data = load_file("data/paper-300.safetensors")
    print("| spec | stlpy + Gurobi (pip licence) | binaries | constraints | mean s / trajectory | solved |")
    print("|---|---|---|---|---|---|")
    for j, (name, spec) in enumerate(specs().items()):
        starts = data["states"][data["spec"] == j][:k, 0, :]
        times, solved, note, size = [], 0, "", ("?", "?")
        for x0 in starts:
            t, rho, size, note = solve(spec, x0)
            if t is None:
                break
            times.append(t)
            solved += rho is not None and rho >= 0.25 - 1e-6
        mean = f"{np.mean(times):.3f}" if times else "-"
        print(f"| {name} | {note} | {size[0]} | {size[1]} | {mean} | {solved}/{len(starts)} |")


if __name__ == "__main__":
    main()
