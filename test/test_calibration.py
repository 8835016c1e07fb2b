"""Coulomb friction calibration against the paper's residuals (docs/calibration.md).

Full dynamics (MuJoCo) through the controller's exact move logic (run_move), the paper's laws and
gains, a tight position tolerance (0.05 deg) so the residual is the friction's.
"""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))

from calibrate_friction import CALIBRATED_COULOMB, run_experiment, with_coulomb  # noqa: E402
from gravsnake_control.robot.description import load_description  # noqa: E402

DESC = load_description("prototype")
CAL = with_coulomb(DESC, CALIBRATED_COULOMB, joints={"joint_2"})


def test_experiment_1_ends_half_a_degree_from_the_target():
    r = run_experiment(CAL, "experiment_1", "full")
    assert r.residual == pytest.approx(0.5, abs=0.15)
    assert r.max_tilt < 1.5 and r.max_true_tilt < 1.5


def test_experiment_2_ends_close_but_is_not_the_paper_at_12_s():
    """Experiment 2 on this description starts 1.9 deg from the gravity-free direction (alpha is
    -8.1 deg with link 3 at 0, not the paper's -3.2: docs/calibration.md), so it begins with an
    escape phase and lags the paper's schedule: at 12 s it is about 1.2 deg off, not 0.3. What
    holds: it ends within a tenth of a degree of the target with the tilt under the limit."""
    r = run_experiment(CAL, "experiment_2", "full")
    assert abs(r.final) < 0.15
    assert 0.3 < r.residual < 2.0          # the documented deviation from the paper, measured
    assert r.max_tilt < 1.5 and r.max_true_tilt < 1.5


def test_description_holds_the_calibrated_value():
    assert DESC.links[1].coulomb == pytest.approx(CALIBRATED_COULOMB)
