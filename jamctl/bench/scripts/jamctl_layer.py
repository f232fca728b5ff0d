"""The same runs as :mod:`.scipy_layer` through jamctl's public API, as a user's script would
(fresh process, no plots): prints JSON with the strain at T_CHECK and at T_END.

Usage: python -m jamctl.bench.scripts.jamctl_layer SCENE CELLS T_END LEVEL RELTOL T_CHECK
SCENE is ``band`` (the layered band scene) or ``fig4`` (its homogeneous 1.1 case).
"""

import json
import sys

import numpy as np

import jamctl


def main():
    name, cells, t_end, level = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
    reltol, t_check = float(sys.argv[5]), float(sys.argv[6])
    file = {"band": "layered_disordered_band", "fig4": "fig4_double_reversal"}[name]
    scene = jamctl.load_scene(
        file,
        {"loading.levels": [float(level)], "loading.reversal_times": [0.0],
         "loading.t_end": t_end},
        cells=cells, reltol=reltol, abstol=reltol * 1e-2,
    )  # fmt: skip
    case = jamctl.simulate(scene)[0]
    k = int(np.nonzero(case.t_hat >= t_check)[0][0])
    print(
        json.dumps(
            {
                "gamma_check": float(case.gamma[k]),
                "t_check": float(case.t_hat[k]),
                "gamma": float(case.gamma[-1]),
            }
        )
    )


if __name__ == "__main__":
    main()
