#!/usr/bin/env python3
"""Draws the sample-selection figure (paper Fig. 3) from a dataset's selection.json:
the trajectory, one query (green), its forward and backward positives (blue), negatives (red)
and the poses rejected around it (black). Usage: plot_selection.py selection.json out.png"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def arrows(ax, poses, color, label, scale=3.0, **kw):
    if not poses:
        return
    ax.quiver([p["x"] for p in poses], [p["y"] for p in poses],
              [p["hx"] * scale for p in poses], [p["hy"] * scale for p in poses],
              color=color, angles="xy", scale_units="xy", scale=1, width=0.004, label=label, **kw)


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    with open(sys.argv[1]) as f:
        sel = json.load(f)
    fig, (whole, close) = plt.subplots(1, 2, figsize=(13, 6))
    xs = [p[0] for p in sel["trajectory"]]
    ys = [p[1] for p in sel["trajectory"]]
    for ax in (whole, close):
        ax.plot(xs, ys, color="0.75", linewidth=1, label="trajectory")
        arrows(ax, sel.get("negatives", []), "tab:red", "negatives")
        arrows(ax, sel.get("rejected", []), "black", "rejected")
        arrows(ax, sel.get("forward_positives", []), "tab:cyan", "forward positives")
        arrows(ax, sel.get("backward_positives", []), "tab:blue", "backward positives")
        arrows(ax, [sel["query"]], "tab:green", "query", scale=5.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    q = sel["query"]
    r = sel["window_m"][1] * 1.6
    close.set_xlim(q["x"] - r, q["x"] + r)
    close.set_ylim(q["y"] - r, q["y"] + r)
    whole.set_title("Run and the query's negatives")
    close.set_title("Around the query: backward window %.0f-%.0f m, FOV %.0f°"
                    % (sel["window_m"][0], sel["window_m"][1], sel["hfov_deg"]))
    close.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
