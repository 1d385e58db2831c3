#!/usr/bin/env python3
"""Draws `retrace train sweep-window`'s window_sweep.csv like the paper's Fig. 4: training and
validation loss, and their gap, per backward window.  Usage: plot_window_sweep.py CSV PNG"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main():
    with open(sys.argv[1]) as f:
        rows = list(csv.DictReader(f))
    labels = ["%s-%s m" % (r["window_min_m"], r["window_max_m"]) for r in rows]
    x = range(len(rows))
    fig, (ax_loss, ax_gap) = plt.subplots(1, 2, figsize=(10, 4))
    ax_loss.plot(x, [float(r["train_loss"]) for r in rows], "o-", label="training loss")
    ax_loss.plot(x, [float(r["val_loss"]) for r in rows], "s-", label="validation loss")
    ax_loss.set_ylabel("triplet loss (epoch with the best validation loss)")
    ax_loss.legend()
    ax_gap.bar(x, [float(r["generalisation_gap"]) for r in rows], color="tab:red")
    ax_gap.set_ylabel("generalisation gap (validation - training)")
    for ax in (ax_loss, ax_gap):
        ax.set_xticks(list(x))
        ax.set_xticklabels(labels, rotation=30)
        ax.set_xlabel("backward window")
        ax.grid(alpha=0.3)
    for i, r in enumerate(rows):
        ax_gap.annotate("%s pairs" % r["train_backward_pairs"], (i, 0), ha="center", va="bottom", fontsize=7)
    fig.suptitle("Backward-window sweep (paper Fig. 4)")
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
