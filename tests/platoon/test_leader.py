"""Leader profiles: the distance driven is the integral of the speed, in closed form."""

import numpy as np
import pytest
from scipy.integrate import quad

from platoon.config import experiment_from_dict
from platoon.leader import leader_profile


def chirp(f0: float, f1: float | None, duration: float, start: float):
    leader = {"profile": "chirp", "speed_mps": 20.0, "amplitude_mps": 1.3, "frequency_hz": f0,
              "start_s": start}
    if f1 is not None:
        leader["frequency_end_hz"] = f1
    return leader_profile(experiment_from_dict({"name": "c", "duration_s": duration,
                                                "leader": leader}))


@pytest.mark.parametrize(("f0", "f1", "duration", "start"), [
    (0.005, 0.5, 150.0, 5.0),     # the delay test's sweep (Fresnel argument 0.12)
    (0.1, None, 60.0, 5.0),       # default end: 10 f0
    (0.5, 0.005, 150.0, 5.0),     # sweeping down (sign of the rate), z = 12
    (0.3, 0.3001, 100.0, 0.0),    # nearly constant: z = 424, quadrature
    (1.0, 1.0, 50.0, 2.0),        # no sweep at all
])
def test_chirp_distance_is_the_integral_of_its_speed(f0, f1, duration, start):
    """The closed form (Fresnel integrals) against adaptive quadrature of v_L itself, at
    times across the sweep: a sign or a shift wrong in the completed square is off by
    metres."""
    prof = chirp(f0, f1, duration, start)
    for t in np.linspace(0.0, duration, 41):
        want = prof.spec.speed_mps * min(t, start)
        if t > start:
            want += quad(prof.speed, start, t, limit=2000, epsabs=1e-12, epsrel=1e-13)[0]
        assert prof.distance(t) == pytest.approx(want, abs=1e-9), t
