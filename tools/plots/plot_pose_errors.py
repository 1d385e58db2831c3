#!/usr/bin/env python3
"""Draws the pose-error distributions from `retrace eval pose`'s pose_eval.json: cumulative
distributions of the translation error (m) and the rotation error (deg), one curve per model and
case (forward solid, backward dashed), the median in the legend.
Usage: plot_pose_errors.py pose_eval.json out.png"""
import json
import statistics
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def cdf(ax, values, **style):
    values = sorted(values)
    n = len(values)
    ax.step(values, [(i + 1) / n for i in range(n)], where="post", **style)


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    with open(sys.argv[1]) as f:
        result = json.load(f)
    fig, axes = plt.subplots(1, 2, figsize=(14, 5), sharey=True)
    for index, model in enumerate(result["models"]):
        colour = "C%d" % index
        for backward, case, line in [(False, "forward", "-"), (True, "backward", "--")]:
            rows = [e for e in model["pair_errors"] if e[1] == backward]
            if not rows:
                continue
            for ax, column, unit in [(axes[0], 2, "m"), (axes[1], 3, "°")]:
                values = [e[column] for e in rows]
                cdf(ax, values, color=colour, linestyle=line,
                    label="%s %s (n=%d, median %.2f%s)" % (model["label"], case, len(values),
                                                            statistics.median(values), unit))
    axes[0].set_xlabel("translation error (m)")
    axes[1].set_xlabel("rotation error (deg)")
    axes[0].set_ylabel("fraction of pairs")
    for ax in axes:
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("Relative pose errors (cumulative), forward solid, backward dashed")
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
