"""Coulomb friction calibration against the paper's residuals (docs/calibration.md).

Full dynamics (MuJoCo) through the controller's exact move logic (run_move), the paper's laws and
gains, a tight position tolerance (0.05 deg) so the residual is the friction's.
"""

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))

from calibrate_friction import CALIBRATED_COULOMB, run_experiment, with_coulomb  # noqa: E402
from gravsnake_control.description import load_description  # noqa: E402

DESC = load_description("prototype")
CAL = with_coulomb(DESC, CALIBRATED_COULOMB, joints={"joint_2"})


def test_experiment_1_ends_half_a_degree_from_the_target():
    r = run_experiment(CAL, "experiment_1", "full")
    assert r.residual == pytest.approx(0.5, abs=0.15)
    assert r.max_tilt < 1.5 and r.max_true_tilt < 1.5


@pytest.mark.xfail(strict=True, reason=(
    "experiment_2's configuration has alpha = -8.1 deg on this description (th0 = 1.9 deg, escape "
    "phase), not the paper's -3.2; its error at 12 s is the escape lag (1.2 deg at best), not friction. "
    "See docs/calibration.md"))
def test_experiment_2_is_a_third_of_a_degree_off_at_12_s():
    r = run_experiment(CAL, "experiment_2", "full")
    assert r.residual == pytest.approx(0.3, abs=0.15)
    assert r.max_tilt < 1.5 and r.max_true_tilt < 1.5


@pytest.mark.xfail(strict=True, reason="calibrated value not written to prototype.yaml yet "
                   "(test_description pins 0.02 <= coulomb <= 0.05)")
def test_description_holds_the_calibrated_value():
    assert DESC.links[1].coulomb == pytest.approx(CALIBRATED_COULOMB)
