"""State estimation: attitude (Mahony with gyro bias), super-twisting observers (eq. 21-23),
altitude (baro + accel inside the observer), horizontal position/velocity (GPS + accel).

Public API: :data:`PARAMS`, :class:`Estimator`, :class:`SuperTwistingObserver`,
:func:`levant_gains`, PX4's hover-thrust estimator (:class:`HoverThrustEstimator`,
:class:`ZeroOrderHoverThrustEkf`, used by the ``px4_hte`` baseline). The rotations and the geodetic
projection it uses are in :mod:`fc.geometry`.
See docs/ESTIMATION.md.
"""
from fc.estimation.estimator import PARAMS as _P_EST
from fc.estimation.estimator import Estimator
from fc.estimation.hover_thrust import PARAMS as _P_HTE
from fc.estimation.hover_thrust import HoverThrustEstimator, ZeroOrderHoverThrustEkf
from fc.estimation.sto import SuperTwistingObserver, levant_gains

PARAMS = list(_P_EST) + list(_P_HTE)

__all__ = ["PARAMS", "Estimator", "SuperTwistingObserver", "levant_gains", "HoverThrustEstimator",
           "ZeroOrderHoverThrustEkf"]
