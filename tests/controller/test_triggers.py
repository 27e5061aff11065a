"""Trigger rules: eq. 20 as printed degenerates; the self rule's claims hold when they should."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller.config import load_config, parse_config
from controller.ocp import Ocp
from controller.sim import simulate
from controller.triggers import PaperRule, make_rule


def test_paper_lhs_decreases_with_d_so_the_rule_is_classic() -> None:
    cfg = load_config("paper").with_rule("paper")
    rule = make_rule(cfg, cfg.model.horizon)
    assert isinstance(rule, PaperRule)
    sol = Ocp(cfg).solve(np.array(cfg.start.pose), np.array(cfg.goal.pose))
    choice = rule.choose(sol, np.array(cfg.goal.pose))
    lhs, rhs = np.array(choice.inequality["lhs"]), np.array(choice.inequality["rhs"])
    assert np.all(np.diff(lhs) < 0)  # about 21, 7, 2.3, 0.7, 0.2 (PAPER-NOTES)
    assert 20 < lhs[0] < 23 and 0.1 < lhs[-1] < 0.3
    assert np.all(np.diff(rhs) > 0)
    assert choice.d == 1  # "the first d that violates (20)"


def test_paper_rule_in_closed_loop_reports_every_trigger() -> None:
    m = simulate(load_config("paper").with_rule("paper")).metrics
    assert m["triggers"] == m["steps"] == 253


def test_self_rule_claims_hold_at_every_trigger() -> None:
    cfg = load_config("paper").with_rule("self")
    run = simulate(cfg)
    claims = [d for d in run.decisions if d.triggered and "verify" in d.inequality]
    assert len(claims) > 20
    for d in claims:
        residual, eps, j_cand, bound, certified = d.inequality["verify"]
        if d.reason is not None and d.reason.startswith("guarantee void"):
            assert residual > eps
            continue
        assert residual <= eps * (1 + 1e-9)
        assert j_cand <= bound + 1e-9 * max(1.0, abs(bound))
        assert certified == 1.0
    assert run.metrics["fov_violations"] == 0
    assert run.metrics["triggers"] < 0.6 * run.metrics["steps"]


def test_self_rule_records_void_when_the_disturbance_exceeds_its_bound() -> None:
    # The plant's current is three times what the controller is told (w_bar too small).
    cfg = parse_config(
        {
            "trigger": {"rule": "self", "w_bar": 0.002, "adapt_w": False},
            "model": {"observer": False},
        }
    )
    cfg = replace(cfg, disturbance=replace(cfg.disturbance, current_speed=0.05))
    run = simulate(cfg)
    void = [d for d in run.decisions if d.reason and d.reason.startswith("guarantee void")]
    assert void, "an exceeded bound must be recorded"
    for d in void:
        residual, eps = d.inequality["verify"][:2]
        assert residual > eps
        assert "exceeds the bound" in (d.reason or "")
