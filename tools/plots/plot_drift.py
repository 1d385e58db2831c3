#!/usr/bin/env python3
"""Draws the drift figure from `retrace eval drift`'s drift_eval.json: ground truth, dead-reckoned
odometry and (if optimised) odometry with loop closures, each after rigid SE(2) alignment to the
ground truth, with the ATE in the legend and the loop-closure edges on the optimised path.
Usage: plot_drift.py drift_eval.json out.png"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLOURS = {"odometry": "#d7191c", "odometry+loop_closures": "#2b83ba"}


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    with open(sys.argv[1]) as f:
        result = json.load(f)
    fig, ax = plt.subplots(figsize=(9, 8))
    truth = result["ground_truth_xy"]
    ax.plot([p[0] for p in truth], [p[1] for p in truth], color="black", lw=1.5, label="ground truth")
    for est in result["estimates"]:
        xy = est["aligned_xy"]
        ax.plot([p[0] for p in xy], [p[1] for p in xy], color=COLOURS.get(est["estimate"], None), lw=1.0,
                label="%s: ATE RMSE %.2f m" % (est["estimate"], est["ate_rmse_m"]))
        if est["loop_closures"]:
            for a, b in result["loops"]:
                ax.plot([xy[a][0], xy[b][0]], [xy[a][1], xy[b][1]], color="#fdae61", lw=0.6, alpha=0.7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    ax.set_title("Drift: %d keyframes, %d loop closures (orange)" % (result["counts"]["nodes"],
                                                                   result["counts"]["loop_closures"]))
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
