"""rtctl.study.sensitivity's diagnosis of where two runs part (no study run: arrays made by hand)."""

import math

import numpy as np

from rtctl.study.sensitivity import TARGET, divergence, encoder_count_rad


def _cols(t, theta_meas, z, theta):
    return {"t": t, "theta_meas": theta_meas, "true_z_tip": z, "true_theta": theta}


def test_divergence_finds_the_first_count_that_differs_and_the_growth_after_it():
    count = 2 * math.pi / 4096
    t = np.arange(0, 3.0, 2e-3)
    theta = 0.26 * (1 - np.exp(-t / 0.2))
    q = np.floor(theta / count) * count
    z = 0.02 * np.exp(-t) * np.cos(20 * t)
    # b: the true hub 1e-7 rad off (no count differs) until 1.2 s, then one count more on the
    # encoder and a 0.5 mm tip difference from then on (a bounded jump)
    late = t >= 1.2
    b = _cols(t, q + np.where(late, count, 0.0), z + np.where(late, 5e-4, 1e-9), theta + 1e-7)
    d = divergence(_cols(t, q, z, theta), b, count)
    assert d["first_count_s"] == t[np.argmax(late)]
    ulp_z, ulp_th = 2 * np.spacing(0.02), 2 * np.spacing(0.26)     # round-off of z + d - z, θ + d - θ
    assert abs(d["max_dz_before_m"] - 1e-9) <= ulp_z
    before = [g for g in d["growth"] if g["to_s"] <= 1.0]
    after = [g for g in d["growth"] if g["to_s"] >= 1.5]
    assert all(abs(g["max_dz_m"] - 1e-9) <= ulp_z for g in before)
    assert all(abs(g["max_dz_m"] - 5e-4) <= ulp_z for g in after)
    assert all(abs(g["max_dtheta_rad"] - 1e-7) <= ulp_th for g in d["growth"])
    # no encoder (an ideal sensor): no count to find
    assert divergence(_cols(t, q, z, theta), b, None)["first_count_s"] is None


def test_encoder_count_of_the_true_plant_its_key_over_its_rig():
    assert encoder_count_rad({"rig": "rotflex"}) == 2 * math.pi / 4096
    assert encoder_count_rad({"rig": "rotflex", "encoder_counts_per_rev": 0}) is None
    assert encoder_count_rad({"rig": "paper"}) is None        # ideal sensors
    assert 0 < TARGET < 1
