"""State estimation (pure numpy/filterpy; no cv2 or I/O libraries here)."""

from quadlog.estimation.kalman import RelativeKalman  # noqa: F401
from quadlog.estimation.onboard import ImuHistory, OnboardEstimator  # noqa: F401
