"""docs/rig/paper-sim-envelope.toml, the paper-sim candidate for envelope-20 (#20 item 5;
docs/study.md "paper-sim over envelope-20: the fault-window tips and mu_hat's drift"): the
shipped paper-sim with the deflection plan and (24)'s leak toward mu_hat(0), off by default."""

import dataclasses
from pathlib import Path

from rtctl.control.gains import HIFTCGains
from rtctl.run.config import load_run_config
from rtctl.study.scenarios import load_scenarios
from rtctl.study.study import evaluate, run_one, study_config

RIG = Path(__file__).resolve().parents[2] / "docs" / "rig"
CANDIDATE = str(RIG / "paper-sim-envelope.toml")


def test_the_candidate_is_paper_sim_with_two_keys_and_both_are_off_by_default():
    cand = load_run_config(CANDIDATE).to_dict()
    shipped = load_run_config("paper-sim").to_dict()
    assert cand["controller"]["params"] == {**shipped["controller"]["params"], "deflection_plan": True,
                                            "kappa_mu": 2.0}
    cand["controller"]["params"] = shipped["controller"]["params"]
    cand.pop("source", None), shipped.pop("source", None)
    assert cand == shipped                                   # everything else is paper-sim's
    assert HIFTCGains().kappa_mu == 0.0                      # the paper's (24), as shipped


def test_the_draw_whose_mu_hat_drifted_into_chatter_completes_with_the_candidate():
    # env20-006: 500 Hz, hub I x 0.81, mu 0.355, faults; mu_hat fell 0.32 -> 0.24 and the
    # run stopped on `chatter` at 16.9 s with the deflection plan alone
    s = next(x for x in load_scenarios("envelope-20") if x.name == "env20-006")
    s = dataclasses.replace(s, seeds=1)
    plan = run_one((s, "hiftc-tuned", False, None, {"deflection_plan": True}, study_config("paper-sim")))
    cand = run_one((s, "hiftc-tuned", False, None, None, study_config(CANDIDATE)))
    assert plan.stop_reason == "chatter"
    ok, failed = evaluate(cand.metrics, s, cand.stop_reason)
    assert ok, failed
