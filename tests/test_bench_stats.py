"""The benchmark's own arithmetic (bench/run.py): how it orders alternating cases and turns
their rounds into ratios. Speed itself is the benchmark's business, never a test's; this checks
that a drifting machine cannot bias the numbers it reports."""
from __future__ import annotations

import statistics

import pytest

from bench import run


def test_each_round_starts_one_case_further_on(monkeypatch, tmp_path):
    order: list[str] = []

    def timed(label, argv, log):
        order.append(label)
        return {"seconds": 1.0, "maxrss_mb": 1.0, "tree_rss_mb": 1.0}

    monkeypatch.setattr(run, "_timed", timed)
    monkeypatch.setattr(run.os, "sync", lambda: None)
    cases = {name: (lambda o, z: ["true"]) for name in ("floor", "tool", "tool2")}
    run.alternate(cases, tmp_path, 4, lambda msg: None)
    assert order == ["floor", "tool", "tool2",
                     "tool", "tool2", "floor",
                     "tool2", "floor", "tool",
                     "floor", "tool", "tool2"]


def test_a_ratio_pairs_each_round_with_its_own_floor():
    # the tool costs 1.25x its floor in every round, but the machine slows down by half in
    # round 3, between that round's floor and its tool: the median tool time (a slow round)
    # over the median floor time (a fast one) would say 1.875
    m = {"floor": {"seconds": [1.0, 1.0, 1.0, 1.5, 1.5]},
         "tool": {"seconds": [1.25, 1.25, 1.875, 1.875, 1.875]}}
    assert statistics.median(m["tool"]["seconds"]) / statistics.median(m["floor"]["seconds"]) == 1.875
    assert run._ratio(m, "tool", "floor") == pytest.approx(1.25)
    assert run._ratio(m, "floor", "tool") == pytest.approx(0.8)
    assert run._ratio(None, "tool", "floor") is None
    assert run._ratio(m, "tool", "missing") is None
