#!/usr/bin/env python3
"""Draws the causal loop-closure figure (the paper's localisation figures) from `retrace eval loop`'s
loop_eval.json: the ground-truth path, every query keyframe coloured by its outcome, and lines from
query to match for each candidate (green valid, red invalid). Left: all candidates (before
confidence sharing); right: accepted only (after).
Usage: plot_loop.py loop_eval.json out.png"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

OUTCOMES = [
    ("no_match", "no match", "#bbbbbb"),
    ("single_valid", "single valid", "#1a9641"),
    ("multiple_valid", "multiple valid", "#2b83ba"),
    ("valid_with_false_positives", "valid + false positives", "#fdae61"),
    ("invalid", "invalid", "#d7191c"),
]


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    with open(sys.argv[1]) as f:
        result = json.load(f)
    fig, axes = plt.subplots(1, 2, figsize=(15, 7))
    path = result["ground_truth_xy"]
    for ax, stage, title in zip(axes, ["before", "after"], ["all candidates", "accepted (confidence sharing)"]):
        ax.plot([p[0] for p in path], [p[1] for p in path], color="#999999", lw=0.8, zorder=1)
        for c in result["candidates"]:
            if stage == "after" and not c["accepted"]:
                continue
            q, m = c["query_xy"], c["match_xy"]
            ax.plot([q[0], m[0]], [q[1], m[1]], color="#1a9641" if c["valid"] else "#d7191c", lw=0.6,
                    alpha=0.6, zorder=2)
        counts = next(s for s in result["stages"] if s["stage"] == stage)["outcomes"]
        for key, label, colour in OUTCOMES:
            pts = [k for k in result["keyframes"] if k[stage] == key]
            ax.scatter([k["x"] for k in pts], [k["y"] for k in pts], s=10 if key == "no_match" else 22,
                       color=colour, label="%s (%d)" % (label, counts[key]), zorder=3)
        scores = next(s for s in result["stages"] if s["stage"] == stage)
        ax.set_title("%s: precision %.2f, recall %.2f (same %.2f/%.2f, opposite %.2f/%.2f)" % (
            title, scores["all"]["precision"], scores["all"]["recall"], scores["same"]["precision"],
            scores["same"]["recall"], scores["opposite"]["precision"], scores["opposite"]["recall"]), fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_ylabel("y (m)")
    fig.suptitle("Loop closure per query keyframe: valid within %.1f m (opposite: heading > 90°)"
                 % result["options"]["radius_m"])
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
