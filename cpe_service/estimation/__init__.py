"""Estimation: clock angle and heading of the probe from its IMUs (UKF).

``Estimator(config).feed(records) -> (poses, events)`` (ARCHITECTURE.md).
Modules: :mod:`.ukf` (the filter), :mod:`.averaging` (raw samples -> filter
updates), :mod:`.acquisition` (first pose from the inverse model, side of the
pipe), :mod:`.encoders` (axial / differential-drive position),
:mod:`.incline` (online incline check), :mod:`.estimator` (the pipeline).
"""

from .estimator import Estimator

__all__ = ["Estimator"]
