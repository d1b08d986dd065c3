"""The shipped policies (policies/*.pt, from the best study's median seed) still fly.

A change of the env, the transforms or the networks that breaks a shipped policy
fails here: SAC must keep >= 99 % on test II with the start jitter, deterministic.
"""

from pathlib import Path

import pytest

from uavrl.evaluate import evaluate_policy, load_policy

POLICIES = Path(__file__).resolve().parent.parent / "policies"


@pytest.mark.skipif(not (POLICIES / "sac.pt").is_file(), reason="policies/sac.pt is not shipped yet (issue 9)")
def test_shipped_sac_keeps_99_percent_on_test_ii():
    actor, recipe = load_policy(POLICIES / "sac.pt")
    m = evaluate_policy(actor, "test_sudden_threat", 300, "deterministic", 5.0, 10.0, recipe.env, seed=123)
    assert m["success_rate"] >= 0.99, m
    assert (POLICIES / "sac.pt").stat().st_size < 10 * 2**20
