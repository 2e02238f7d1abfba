"""The true lumped disturbance (one function for both runners) against a closed form."""
import math

import numpy as np
import pytest

from autopilot.control.path_controller import controller_config
from hil.track import true_disturbance

K, T = 0.38, 297.75          # the paper preset's design Nomoto model [1/s], [s]


@pytest.mark.parametrize("rudder_deg, d_rad_s2", [(0.0, 0.0), (10.0, 0.0), (-5.0, 2e-4), (20.0, -1e-3)])
def test_f_is_the_disturbance_of_a_nomoto_ship(rudder_deg, d_rad_s2):
    # T r' + r = K delta + T d from rest, delta and d constant: r = (K delta + T d)(1 - e^(-t/T)),
    # r' = (K delta / T + d) e^(-t/T); so r' + r/T - (K/T) delta = d at every t
    delta = math.radians(rudder_deg)
    t = np.linspace(0.0, 3000.0, 301)
    decay = np.exp(-t / T)
    r = (K * delta + T * d_rad_s2) * (1.0 - decay)
    r_dot = (K * delta / T + d_rad_s2) * decay
    f = true_disturbance(r_dot, r, np.full_like(t, delta), gain_per_s=K, time_constant_s=T)
    assert f.shape == t.shape
    assert np.max(np.abs(f - d_rad_s2)) < 1e-15


def test_scalars_and_the_design_values_of_a_config():
    h = controller_config({"preset": "paper"}).heading
    # yaw acceleration 1e-3, r 0.02 rad/s, rudder 0.1 rad: 1e-3 + 0.02/T - (K/T) 0.1
    f = true_disturbance(1e-3, 0.02, 0.1, gain_per_s=h.nomoto_gain_per_s,
                         time_constant_s=h.nomoto_time_constant_s)
    assert f == pytest.approx(1e-3 + 0.02 / T - K / T * 0.1, rel=1e-12)
    assert (h.nomoto_gain_per_s, h.nomoto_time_constant_s) == (K, T)
