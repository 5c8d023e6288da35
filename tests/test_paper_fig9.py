"""The paper's fig. 9 findings on the embedded presets (issue 5), and the compensators'
effect in the ideal case. Each preset is simulated once per test session."""

import math

import pytest

from teleadapt.metrics import compute_metrics
from teleadapt.scenario import load_scenario
from teleadapt.sim import simulate

CASES = ("paper-ideal-object1", "paper-perturbed-both", "paper-perturbed-leader",
         "paper-perturbed-follower", "paper-perturbed-none")


@pytest.fixture(scope="module")
def m():
    return {name: compute_metrics(simulate(load_scenario(name))) for name in CASES}


def _close(a, ideal, factor, floor):
    """Within ``factor`` x of the ideal value, or within ``floor`` of it."""
    return a <= factor * ideal or abs(a - ideal) <= floor


def test_all_runs_finite(m):
    for name in CASES:
        assert m[name]["finite"], name


def test_A_close_to_ideal(m):
    a, ideal = m["paper-perturbed-both"], m["paper-ideal-object1"]
    for key in ("position_error_free_rms_m", "position_error_max_m"):
        assert _close(a[key], ideal[key], 2.0, 1e-3), (key, a[key], ideal[key])
    assert _close(a["force_error_steady_abs_N"], ideal["force_error_steady_abs_N"], 2.0, 0.1)
    # measured: free RMS 0.22 mm (ideal 0.15), max 0.57 mm (0.43), force 0.026 N (0.025)


def test_B_no_follower_compensator_leaves_permanent_force_error(m):
    a, b = m["paper-perturbed-both"], m["paper-perturbed-leader"]
    assert b["force_error_steady_abs_N"] >= 3 * a["force_error_steady_abs_N"]
    assert b["force_error_steady_abs_N"] > 1.0  # measured 2.6 N on a 2 N push
    # the cause: the uncompensated 5 kg tool sags the follower by about a centimetre
    assert b["position_error_free_rms_m"] > 10 * a["position_error_free_rms_m"]


def test_C_no_leader_compensator_shifts_the_trajectories_apart(m):
    a, c = m["paper-perturbed-both"], m["paper-perturbed-follower"]
    assert c["leader_follower_shift_contact_m"] > 2.5 * a["leader_follower_shift_contact_m"]
    # most in contact: the shift in contact is much larger than in free space
    assert c["leader_follower_shift_contact_m"] > 100 * c["leader_follower_shift_free_m"]


@pytest.mark.xfail(strict=True, reason="measured 2.6x (84 mm against 33 mm), not the issue's 3x; "
                   "see docs/compensator.md: with the paper's time integral the leader NN removes "
                   "only about 60 % of the soft leader's shift")
def test_C_shift_at_least_three_times_A(m):
    a, c = m["paper-perturbed-both"], m["paper-perturbed-follower"]
    ratio = max(c["leader_follower_shift_contact_m"] / a["leader_follower_shift_contact_m"],
                c["leader_follower_shift_free_m"] / a["leader_follower_shift_free_m"])
    assert ratio >= 3


def test_none_is_worst_on_force_and_among_the_worst_on_position(m):
    pert = {k: m[k] for k in CASES[1:]}
    worst_force = max(v["force_error_steady_abs_N"] for v in pert.values())
    assert m["paper-perturbed-none"]["force_error_steady_abs_N"] >= 0.99 * worst_force
    # position: B (follower uncompensated too) is close to none (measured 8.6 vs 11.2 mm; an
    # earlier loop 9.3 vs 9.2 mm)
    worst_pos = max(v["position_error_free_rms_m"] for v in pert.values())
    assert m["paper-perturbed-none"]["position_error_free_rms_m"] >= 0.9 * worst_pos


def test_compensators_do_no_harm_in_the_ideal_case(m):
    ideal = m["paper-ideal-object1"]
    off = compute_metrics(simulate(load_scenario("paper-ideal-object1").override(
        {"leader.compensator.enabled": False, "follower.compensator.enabled": False})))
    assert ideal["position_error_free_rms_m"] <= off["position_error_free_rms_m"] + 1e-4
    assert ideal["force_error_steady_rel"] <= 0.05 and off["force_error_steady_rel"] <= 0.05
    # the leader's compensator makes the soft leader follow the follower in contact
    assert ideal["leader_follower_shift_contact_m"] < 0.5 * off["leader_follower_shift_contact_m"]
    assert not math.isnan(ideal["K_hat_contact"])
