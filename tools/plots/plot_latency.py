#!/usr/bin/env python3
"""Latency distribution of a pipeline run from its events (`retrace bench pipeline`): the
cumulative distribution of capture-to-event latency and of each stage, over every keyframe
event, with the latency budget marked.  Usage: plot_latency.py EVENTS.jsonl PNG [BUDGET_MS]"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main():
    budget = float(sys.argv[3]) if len(sys.argv) > 3 else None
    stages = {}
    with open(sys.argv[1]) as f:
        for line in f:
            event = json.loads(line)
            if event.get("type") != "keyframe":
                continue
            for stage, ms in event.get("latency_ms", {}).items():
                stages.setdefault(stage, []).append(ms)
    if "total" not in stages:
        sys.exit("%s: no keyframe events with latency_ms.total" % sys.argv[1])
    fig, (ax_cdf, ax_box) = plt.subplots(1, 2, figsize=(12, 4.5))
    order = ["total"] + sorted(s for s in stages if s != "total")
    for stage in order:
        values = sorted(stages[stage])
        n = len(values)
        ax_cdf.step(values, [(i + 1) / n for i in range(n)], where="post",
                    label=stage, linewidth=2.2 if stage == "total" else 1.2)
    if budget:
        ax_cdf.axvline(budget, color="red", linestyle="--", label="budget %.0f ms" % budget)
    ax_cdf.set_xscale("log")
    ax_cdf.set_xlabel("latency (ms, log scale)")
    ax_cdf.set_ylabel("fraction of keyframes")
    ax_cdf.set_title("Cumulative distribution, %d keyframes" % len(stages["total"]))
    ax_cdf.grid(alpha=0.3, which="both")
    ax_cdf.legend(fontsize=7, loc="lower right")
    ax_box.boxplot([stages[s] for s in order], labels=order, vert=False, whis=(1, 99), showfliers=True)
    ax_box.set_xscale("log")
    ax_box.set_xlabel("latency (ms, log scale); whiskers p1-p99")
    if budget:
        ax_box.axvline(budget, color="red", linestyle="--")
    ax_box.grid(alpha=0.3, which="both")
    fig.suptitle("Pipeline latency: capture to event and per stage")
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
