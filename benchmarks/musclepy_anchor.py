"""Issue 13's anchor for one solve: the six-rod under the Table 2 policy, relaxed by musclepy 1.1.0.

    pip install musclepy==1.1.0          # a benchmark anchor only, not a tenslab dependency
    python benchmarks/musclepy_anchor.py [--repeats 3] [--rod-ratio 2000] [--sweep]

The structure is the one tenslab relaxes (tenslab.relax.solver): the robot's initial geometry
as the start, every node free (no supports, no loads, as tenslab's free-floating form-finding),
the 24 edges as tension-only cables (musclepy elements of type 1 with Young's moduli
[0, E]: no stiffness in compression) whose axial stiffness EA / L0 is the edge's series-spring
k_eff and whose free length L0 is tenslab's rest length d + sum of the springs' l0.

The one difference: tenslab's rods are rigid (each step projects them back to their length),
musclepy has no rigid element, so its struts (type -1) are bars of finite axial stiffness
EA / R0 = rod_ratio x k_eff. A rod carrying C newtons then shortens by C R0 / EA, and the edge
lengths differ from tenslab's by about that: the difference falls as 1 / EA (`--sweep` shows
it), which says both model the same structure in the limit. A stiffer rod costs musclepy more
time steps (its fictitious masses follow the stiffness, eq 19 of Bel Hadj Ali et al. 2011).
Measured on the Table 2 policy (largest rod force 112 N): ratio 1000 gives 1.3e-4 m in 755
steps, 2000 (the default, EA = 7.8e5 N) 6.3e-5 m in 1093 steps, 4000 3.1e-5 m in 1618 steps;
ratio 10000 had not converged after 290 s, so the default is the stiffest rod that agrees to
better than 1e-4 m at a few seconds a solve.

musclepy's equilibrium test is |residual| <= atol on every degree of freedom (loads are zero,
so its rtol plays no part); tenslab's is |residual| < tol on every node's force vector.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

ROD_RATIO = 2000.0  # rod axial stiffness EA / R0 as a multiple of the edges' k_eff (the default)
ATOL = 1e-6  # N, musclepy's residual tolerance per degree of freedom, as tenslab's tol 1e-6 N
MAX_STEPS = 200_000


def available() -> bool:
    try:
        import musclepy  # noqa: F401
    except ImportError:
        return False
    return True


def version() -> str:
    import musclepy
    return musclepy.__version__


def build_truss(robot, d, rod_ratio: float = ROD_RATIO):
    """The robot under actuation `d` ([n_edges], m) as a musclepy PyTruss: rods first, then edges.

    Units as musclepy wants them: area in mm2, Young's moduli in MPa, so EA in N (area 1 mm2,
    E = EA in MPa).
    """
    from musclepy import PyElements, PyNodes, PyTruss
    d = np.asarray(d, float)
    n_rods, n_edges = len(robot.rods), robot.n_edges
    rod_length = np.broadcast_to(np.asarray(robot.rod_length, float), (n_rods,))
    k_eff = np.broadcast_to(np.asarray(robot.k_eff, float), (n_edges,))
    rest = d + robot.l0_sum  # tenslab's rest length of each edge (solver.relax)
    k_rod = rod_ratio * float(k_eff.max())
    ea = np.concatenate([k_rod * rod_length, k_eff * rest])  # EA = k L0
    youngs = np.column_stack([np.concatenate([ea[:n_rods], np.zeros(n_edges)]), ea])  # [compression, tension]
    nodes = PyNodes(initial_coordinates=np.array(robot.initial_positions, float),
                    dof=np.ones((robot.n_nodes, 3), bool))  # all free (musclepy's default is all fixed)
    elements = PyElements(nodes, type=np.r_[-np.ones(n_rods, int), np.ones(n_edges, int)],
                          end_nodes=np.vstack([robot.rods, robot.edges]), area=np.ones(n_rods + n_edges),
                          youngs=youngs, free_length=np.concatenate([rod_length, rest]))
    return PyTruss(nodes, elements), k_rod


def musclepy_relax(robot, d, rod_ratio: float = ROD_RATIO, atol: float = ATOL) -> dict:
    """One musclepy DR solve (building the truss included): positions, edge lengths and its counters."""
    from musclepy import PyConfigDR, main_dynamic_relaxation
    t0 = time.perf_counter()
    truss, k_rod = build_truss(robot, d, rod_ratio)
    config = PyConfigDR(max_time_step=MAX_STEPS, max_ke_reset=MAX_STEPS, zero_residual_atol=atol)
    state = main_dynamic_relaxation(truss, config=config)
    seconds = time.perf_counter() - t0
    x = state.nodes.coordinates
    n_rods = len(robot.rods)
    return {"positions": x, "lengths": _lengths(x, robot.edges), "rod_lengths": _lengths(x, robot.rods),
            "rod_force": state.elements.tension[:n_rods], "tensions": state.elements.tension[n_rods:],
            "converged": state.is_in_equilibrium(rtol=config.zero_residual_rtol, atol=atol),
            "steps": config.n_time_step, "resets": config.n_ke_reset, "seconds": seconds, "k_rod": k_rod}


def _lengths(x, pairs):
    return np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)


def compare(robot, d, rod_ratio: float = ROD_RATIO, reference=None) -> dict:
    """One musclepy solve against tenslab's relax at tol 1e-9 N (or `reference`, a RelaxResult)."""
    if reference is None:
        from tenslab.relax import relax
        reference = relax(robot, d, tol=1e-9)[0]
    out = musclepy_relax(robot, d, rod_ratio)
    out["max_length_diff"] = float(np.max(np.abs(out["lengths"] - reference.lengths)))
    out["max_tension_diff"] = float(np.max(np.abs(out["tensions"] - reference.tensions)))
    out["rod_error"] = float(np.max(np.abs(out["rod_lengths"] - np.asarray(robot.rod_length, float))))
    return out


def describe(out, robot) -> str:
    rod_length = float(np.max(robot.rod_length))
    return (f"rod EA {out['k_rod'] * rod_length:.3g} N (EA/R0 = {out['k_rod']:.3g} N/m, "
            f"{out['k_rod'] / float(np.max(robot.k_eff)):g} x k_eff), {out['steps']} steps, {out['resets']} resets, "
            f"converged {out['converged']}; vs tenslab (tol 1e-9 N): edge lengths {out['max_length_diff']:.2e} m, "
            f"tensions {out['max_tension_diff']:.2e} N; rods {out['rod_error']:.2e} m short "
            f"(largest rod force {-out['rod_force'].min():.1f} N)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="Solves timed (the median is reported).")
    parser.add_argument("--rod-ratio", type=float, default=ROD_RATIO, help="Rod EA / R0 over k_eff.")
    parser.add_argument("--sweep", action="store_true", help="Also the agreement at rod ratios 10, 100, 1000 (one solve each).")
    args = parser.parse_args()
    if not available():
        raise SystemExit("musclepy is not installed: pip install musclepy==1.1.0")
    from tenslab.policies import load_policy
    from tenslab.relax import relax
    policy = load_policy("table2-mgmc-co")
    robot, d = policy.robot, policy.d
    reference = relax(robot, d, tol=1e-9)[0]
    print(f"musclepy {version()}, six-rod, Table 2 policy (table2-mgmc-co), atol {ATOL:g} N per degree of freedom")
    if args.sweep:
        for ratio in (10.0, 100.0, 1000.0):
            out = compare(robot, d, ratio, reference)
            print(f"   rod ratio {ratio:g}: {out['seconds'] * 1e3:.0f} ms; {describe(out, robot)}")
    runs = [compare(robot, d, args.rod_ratio, reference) for _ in range(args.repeats)]
    seconds = float(np.median([r["seconds"] for r in runs]))
    print(f"   rod ratio {args.rod_ratio:g}: one solve {seconds * 1e3:.0f} ms (median of {args.repeats}); "
          f"{describe(runs[0], robot)}")


if __name__ == "__main__":
    main()
