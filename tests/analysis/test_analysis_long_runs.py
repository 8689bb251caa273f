"""What reports read of a run stays bounded: streamed, decimated, a few followers at full rate.

A 1-hour run of 1000 vehicles (36 M rows) made the run report ask for 59.5 GiB (a dense
analytic solve) and hold the whole table several times over; these tests pin the pieces that
replaced that: :func:`read_steps` against the table it streams, the report's choice of
followers, and a 1000-vehicle run with its report end to end.
"""

import numpy as np
import pandas as pd
import pytest

from platoon.analysis import load_run, read_steps, report
from platoon.config import experiment_from_dict
from platoon.runner import simulate


def _exp(n, duration_s, **over):
    d = {
        "duration_s": duration_s, "step_s": 0.1,
        "platoon": {"size": n, "spacing_m": 4.0, "length_m": 4.0},
        "initial": {"spacing_error_m": [0.0] + [0.5] * (n - 1)},
        "leader": {"profile": "sinusoid", "amplitude_mps": 1.0, "frequency_hz": 0.1},
        "output": {"report": False},
    }
    d.update(over)
    return experiment_from_dict(d)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return simulate(_exp(6, 30.0), tmp_path_factory.mktemp("steps") / "run").path


@pytest.mark.parametrize("every", [1, 3, 7])
def test_read_steps_equals_the_table(run_dir, every):
    traj = load_run(run_dir).trajectories
    wide = traj.pivot_table(index="time_s", columns="vehicle", values="speed_mps")
    t, cols = read_steps(run_dir / "trajectories.parquet", 6, ["speed_mps", "gap_m"],
                         every=every, vehicles=[1, 4])
    np.testing.assert_array_equal(t, wide.index.to_numpy()[::every])
    np.testing.assert_array_equal(cols["speed_mps"], wide[[1, 4]].to_numpy()[::every])
    gap = traj.pivot_table(index="time_s", columns="vehicle", values="gap_m", dropna=False)
    np.testing.assert_array_equal(cols["gap_m"], gap[[1, 4]].to_numpy()[::every])


def test_read_steps_streams_row_groups_and_refuses_other_layouts(run_dir, tmp_path):
    traj = pd.read_parquet(run_dir / "trajectories.parquet")
    small_groups = tmp_path / "groups.parquet"
    traj.to_parquet(small_groups, row_group_size=6 * 4)  # 4 steps per row group
    t, cols = read_steps(small_groups, 6, ["position_m"], every=3)
    t_ref, ref = read_steps(run_dir / "trajectories.parquet", 6, ["position_m"], every=3)
    np.testing.assert_array_equal(t, t_ref)  # decimation counts steps across row groups
    np.testing.assert_array_equal(cols["position_m"], ref["position_m"])
    by_vehicle = tmp_path / "by_vehicle.parquet"
    traj.sort_values(["vehicle", "time_s"]).to_parquet(by_vehicle)
    assert read_steps(by_vehicle, 6, ["position_m"]) is None


def test_report_picks_evenly_spaced_followers(monkeypatch):
    assert report._gamma_vehicles(8) == [2, 3, 4, 5, 6, 7]
    monkeypatch.setattr(report, "MAX_GAMMA_CURVES", 4)
    assert report._gamma_vehicles(6) == [2, 3, 4, 5]
    assert report._gamma_vehicles(1000) == [2, 334, 667, 999]


def test_report_of_the_runner_layout_equals_the_loaded_table(run_dir):
    view = report._view(load_run(run_dir))
    traj = load_run(run_dir).trajectories
    wide = traj.pivot_table(index="time_s", columns="vehicle", values="spacing_error_m",
                            dropna=False)
    pd.testing.assert_frame_equal(view.errors, wide, check_names=False,
                                  check_column_type=False)
    assert sorted(view.gamma_input.vehicle.unique()) == [1, 2, 3, 4, 5]


def test_thousand_vehicle_run_writes_its_report(tmp_path):
    # was: numpy._core._exceptions._ArrayMemoryError (59.5 GiB) in the analytic |Gamma|
    res = simulate(_exp(1000, 3.0, output={"report": True}), tmp_path / "big")
    assert res.status == "ok"
    html = (res.path / "report.html").read_text()
    assert "followers 2, " in html and "of 2..999 (evenly spaced)" in html
    assert html.count("data:image/png;base64,") >= 5


def test_a_corrupt_row_group_is_a_clear_error_not_a_traceback(tmp_path):
    from platoon.cli import main

    res = simulate(_exp(6, 30.0), tmp_path / "run")
    path = res.path / "trajectories.parquet"
    traj = pd.read_parquet(path)
    traj.to_parquet(path, row_group_size=6 * 50, compression="lz4")  # 6 row groups
    data = bytearray(path.read_bytes())
    mid = len(data) // 2  # inside a data page: the footer stays readable
    data[mid:mid + 64] = bytes(range(64))
    path.write_bytes(bytes(data))
    load_run(res.path)  # footer, schema and vehicles are fine
    assert main(["report", str(res.path)]) == 2


def test_followers_a_travelling_disturbance_had_not_settled_in_are_named(tmp_path):
    # a 0.1 Hz leader oscillation travels down 40 compositional followers: after 60 s the
    # errors of the last ones are still growing (or zero); after 400 s all have settled
    res = simulate(_exp(40, 60.0, initial={"spacing_error_m": [0.0] * 40}), tmp_path / "a")
    ss = res.metrics["string_stability"]
    k = ss["growth"]["settled_followers"] + 1  # the first follower not settled
    assert ss["growth"]["followers"] == k - 1  # no growth seen: judged on the settled ones
    assert 2 < k < 39
    # independently, from the trajectories: second-half peak vs first-half peak
    traj = res.trajectories
    t_mid = (traj.time_s.min() + traj.time_s.max()) / 2
    def halves(i):
        e = traj[traj.vehicle == i]
        return (e[e.time_s < t_mid].spacing_error_m.abs().max(),
                e.spacing_error_m.abs().max())
    growing = [b > 1.05 * a and b > 1e-6 for a, b in map(halves, range(1, 40))]
    quiet = [b <= 1e-6 for _, b in map(halves, range(1, 40))]
    assert growing[k - 1] and not growing[k - 2] and not quiet[k - 2]
    assert all(g or q for g, q in zip(growing[k - 1:], quiet[k - 1:], strict=True))
    text = report._run_headline("short", res.metrics)
    assert "cannot be judged yet" in text
    assert f"followers {k}..39 were still growing" in text and f"1..{k - 1}" in text
    long_run = simulate(_exp(40, 400.0, initial={"spacing_error_m": [0.0] * 40}),
                        tmp_path / "b")
    assert long_run.metrics["string_stability"]["growth"]["settled_followers"] == 39
    assert "levels off within the platoon" in report._run_headline("long", long_run.metrics)
