"""State estimation: attitude (Mahony with gyro bias), super-twisting observers (eq. 21-23),
altitude (baro + accel inside the observer), horizontal position/velocity (GPS + accel).

Public API: :data:`PARAMS`, :class:`Estimator`, :class:`SuperTwistingObserver`,
:func:`levant_gains`. The rotations and the geodetic projection it uses are in :mod:`fc.geometry`.
See docs/ESTIMATION.md.
"""
from fc.estimation.estimator import PARAMS, Estimator
from fc.estimation.sto import SuperTwistingObserver, levant_gains

__all__ = ["PARAMS", "Estimator", "SuperTwistingObserver", "levant_gains"]
