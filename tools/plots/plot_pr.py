#!/usr/bin/env python3
"""Draws the place-recognition PR figure (paper IV-A) from `retrace eval place`'s place_eval.json:
one panel per case (forward, backward, all), one curve per model, AUC in the legend.
Usage: plot_pr.py place_eval.json out.png"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CASES = ["forward", "backward", "all"]


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    with open(sys.argv[1]) as f:
        result = json.load(f)
    fig, axes = plt.subplots(1, len(CASES), figsize=(15, 5), sharey=True)
    for ax, case in zip(axes, CASES):
        for model in result["models"]:
            row = next((c for c in model["cases"] if c["case"] == case), None)
            if row is None or not row["pr_curve_recall_precision_threshold"]:
                continue
            curve = row["pr_curve_recall_precision_threshold"]
            # Start at recall 0 with the first point's precision, as the AUC does.
            recall = [0.0] + [p[0] for p in curve]
            precision = [curve[0][1]] + [p[1] for p in curve]
            ax.plot(recall, precision, label="%s (AUC %.3f)" % (model["label"], row["auc"]))
        queries = result["models"][0]["cases"][CASES.index(case)]["queries"] if result["models"] else 0
        ax.set_title("%s: %d queries" % (case, queries))
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.grid(alpha=0.3)
        if ax.lines:  # a case without queries has no curve to label
            ax.legend(loc="lower left", fontsize=8)
    axes[0].set_ylabel("precision")
    opts = result["options"]
    if "pairs" in result["query"]:  # an image folder with ground-truth pairs, no poses
        fig.suptitle("Place recognition on %s: ground-truth pairs from %s"
                     % (result["query"]["images"], result["query"]["pairs"]))
    else:
        fig.suptitle("Place recognition: positives within %.1f m, heading tolerance %.0f°"
                     % (opts["positive_radius_m"], opts["heading_tol_deg"]))
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
