"""Why the grid of a learned path creeps (docs/long_runs.md): move the nominal AWE path out
along its normals by a bump pattern and back along the moved path's normals, as the
re-gridding on normals (``path_parameterization = 'previous'``) leaves a path that the LP
moves back and forth, and print how far the nodes have slipped along the path.

    python benchmarks/normal_ratchet.py [--cycles 200] [--amplitude 0.2]

To first order a cycle slips a node by delta * d delta / d sigma (sigma: arc length): the
normals of the moved path are turned by the slope of the move.
"""

import argparse

import numpy as np

from flexilc.cases.awe import build_awe_case
from flexilc.core import path_through_prediction


def _frame(points, s):
    """Unit tangents and normals at the nodes of the spline through ``points``."""
    d1 = path_through_prediction(points).evaluate(s, 1)
    t = d1 / np.linalg.norm(d1, axis=1)[:, None]
    return t, np.stack([-t[:, 1], t[:, 0]], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--amplitude", type=float, default=0.2, help="bump height (m)")
    args = parser.parse_args()
    n = 200
    s = np.arange(n + 1) / n
    nominal = build_awe_case().path.evaluate(s)
    t0, n0 = _frame(nominal, s)
    delta = args.amplitude * np.sin(2 * np.pi * 3 * s) ** 2  # zero at s = 0 and 1
    points = nominal.copy()
    for cycle in range(1, args.cycles + 1):
        points = points + delta[:, None] * _frame(points, s)[1]  # out
        points = points - delta[:, None] * _frame(points, s)[1]  # and back
        if cycle in (1, 10, 50, args.cycles):
            moved = points - nominal
            ratio = (np.linalg.norm(np.diff(points, axis=0), axis=1)
                     / np.linalg.norm(np.diff(nominal, axis=0), axis=1))
            print(f"cycle {cycle:4d}: slip along the path max "
                  f"{np.abs(np.einsum('ij,ij->i', moved, t0)).max() * 1e3:8.2f} mm, off it "
                  f"{np.abs(np.einsum('ij,ij->i', moved, n0)).max() * 1e3:6.2f} mm, "
                  f"path steps {ratio.min():.3f}-{ratio.max():.3f} of the nominal's")


if __name__ == "__main__":
    main()
