"""The lag-aware third-order compositional law (controller.order = 3) against theory."""

import numpy as np
import pytest
from scipy.linalg import expm

from platoon.cli import main
from platoon.config import experiment_from_dict
from platoon.runner import simulate


def experiment(**over):
    d = {"name": "lag3", "plant": "ideal", "duration_s": 8.0, "step_s": 0.01,
         "platoon": {"size": 2, "spacing_m": 10.0, "length_m": 5.0, "accel_max_mps2": 50.0,
                     "decel_max_mps2": 50.0},
         "initial": {"spacing_error_m": [0.0, 1.0]},
         "leader": {"profile": "constant", "speed_mps": 20.0},
         "controller": {"protocol": "compositional", "order": 3,
                        "L1": {"kind": "linear", "gain": 1.0},
                        "L2": {"kind": "linear", "gain": 2.0},
                        "L3": {"kind": "linear", "gain": 3.0}},
         "actuation": {"lag_s": 0.5},
         "output": {"report": False}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
        if isinstance(d[k], dict):
            d[k] = {key: val for key, val in d[k].items() if val is not None}
    return experiment_from_dict(d)


@pytest.mark.parametrize("lag_s", [0.2, 0.5, 1.5])
def test_the_lag_is_cancelled_and_the_closed_loop_is_the_composition(tmp_path, lag_s):
    """With tau a' = u - a and u = a + tau j, the spacing error of a follower behind a
    constant-speed leader obeys (D + k3)(D + k2)(D + k1) e = 0 (paper eq. (nonlinear_serial),
    n = 3), whatever tau: the continuous-time (rk4) run matches the matrix exponential of the
    companion form from e(0) = 1 m, e'(0) = e''(0) = 0."""
    res = simulate(experiment(actuation={"lag_s": lag_s}), tmp_path / "run")
    f = res.trajectories.query("vehicle == 1")
    t, e = f.time_s.to_numpy(), f.spacing_error_m.to_numpy()
    k1, k2, k3 = 1.0, 2.0, 3.0
    c = np.poly([-k1, -k2, -k3])  # s^3 + c1 s^2 + c2 s + c3
    a = np.array([[0, 1, 0], [0, 0, 1], [-c[3], -c[2], -c[1]]])
    exact = np.array([(expm(a * tk) @ [1.0, 0.0, 0.0])[0] for tk in t])
    np.testing.assert_allclose(e, exact, atol=1e-7)


def test_the_second_order_law_with_the_same_lag_is_not_that_loop(tmp_path):
    """The check above can tell: the second-order law under the same lag leaves the
    third-order response (the lag is not compensated)."""
    exp = experiment(controller={"order": 2, "L3": None})
    f = simulate(exp, tmp_path / "run").trajectories.query("vehicle == 1")
    k = np.poly([-1.0, -2.0, -3.0])
    a = np.array([[0, 1, 0], [0, 0, 1], [-k[3], -k[2], -k[1]]])
    exact = np.array([(expm(a * tk) @ [1.0, 0.0, 0.0])[0] for tk in f.time_s])
    assert np.abs(f.spacing_error_m.to_numpy() - exact).max() > 0.05


@pytest.mark.parametrize(("over", "message"), [
    ({"controller": {"order": 3, "L3": None}}, "controller.L3: order 3 needs"),
    ({"actuation": {"lag_s": 0.0}}, "every follower needs a lag > 0 s"),
    ({"controller": {"protocol": "conventional"}}, "controller.order: order 3 is the "
                                                   "compositional law"),
    ({"controller": {"order": 4}}, "controller.order: 4 is not allowed"),
])
def test_bad_order_3_input_exits_2(tmp_path, capsys, over, message):
    import tomli_w

    d = {"name": "bad", "plant": "ideal", "duration_s": 1.0,
         "controller": {"protocol": "compositional", "order": 3, "L3": {"kind": "linear"}},
         "actuation": {"lag_s": 0.5}}
    for k, v in over.items():
        d[k] = {key: val for key, val in {**d.get(k, {}), **v}.items() if val is not None}
    f = tmp_path / "bad.toml"
    f.write_text(tomli_w.dumps(d))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1
