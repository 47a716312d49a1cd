"""Controller names, gain overrides, and bad gain sets rejected in one line."""

import importlib.util
import sys

import pytest

from rtctl.control.hiftc import HIFTC
from rtctl.control.factories import controller_names, create_controller
from rtctl.core.errors import ConfigError


def test_names():
    assert set(controller_names()) == {"hiftc-paper", "hiftc-tuned", "hiftc", "bc", "pdc", "excite"}
    c = create_controller("hiftc-paper")
    assert isinstance(c, HIFTC) and c.name == "hiftc-paper" and c.gains.k_theta == 4.5


def test_unknown_name_lists_names():
    with pytest.raises(ConfigError) as e:
        create_controller("lqr")
    msg = str(e.value)
    assert "\n" not in msg and all(n in msg for n in ("hiftc-paper", "hiftc-tuned", "bc", "pdc"))


def test_tuned_missing_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtctl.control.hiftc_tuned", None)   # import fails as if absent
    with pytest.raises(ConfigError, match="not available") as e:
        create_controller("hiftc")
    assert "\n" not in str(e.value)


@pytest.mark.skipif(importlib.util.find_spec("rtctl.control.hiftc_tuned") is None,
                    reason="the tuned controller is not written yet")
def test_tuned_alias():
    a, b = create_controller("hiftc"), create_controller("hiftc-tuned")
    assert type(a) is type(b) and a.name == "hiftc-tuned"


def test_override_applies():
    c = create_controller("hiftc-paper", {"k": 2.5, "inverse": "exact", "rho_min": 0.5})
    assert c.gains.k == 2.5 and c.gains.inverse == "exact" and c.gains.rho_min == 0.5
    assert c.gains.beta2 == 0.05      # the rest stays the paper's


@pytest.mark.parametrize("params,needle", [
    ({"k": -1.0}, "controller.params.k = -1.0 is out of range; allowed: > 0"),
    ({"beta2": -0.05}, "controller.params.beta2"),
    ({"gamma_rho": 0.0}, "controller.params.gamma_rho = 0.0 is out of range; allowed: > 0"),
    ({"delta": 0.2}, "controller.params.delta = 0.2 is out of range; allowed: >= 0.25"),
    ({"mu_min": [0.4, 0.2], "mu_max": [0.3, 0.4]}, "projection box (26) is empty"),
    ({"mu_min": [0.3, 0.3], "mu_max": [0.3, 0.4], "mu0": [0.3, 0.3]}, "projection box (26) is empty"),
    ({"mu0": [0.5, 0.3]}, "mu0[0] = 0.5 is out of range"),
    ({"rbf_centres": []}, "rbf_centres is empty"),
    ({"rbf_widths": [1.0, 2.0]}, "rbf_widths has 2 values"),
    ({"rbf_widths": [0.0]}, "rbf_widths[0] = 0.0 is out of range"),
    ({"sigma1": 0.5, "sigma2": 0.8}, "sigma1 = 0.5 must exceed |sigma2|"),
    ({"sign": "plus"}, "controller.params.sign = 'plus' is not allowed"),
    ({"kp": 3.0}, "unknown key controller.params.kp"),
    ({"k": "big"}, "controller.params.k = 'big' has the wrong type"),
])
def test_bad_gain_sets_rejected_one_line(params, needle):
    with pytest.raises(ConfigError) as e:
        create_controller("hiftc-paper", params)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_bad_baseline_gains():
    with pytest.raises(ConfigError, match=r"controller.params.kd = -2.0 is out of range; allowed: >= 0"):
        create_controller("pdc", {"kd": -2.0})
    with pytest.raises(ConfigError, match="unknown key controller.params.alpha_x"):
        create_controller("bc", {"alpha_x": 1.0})
