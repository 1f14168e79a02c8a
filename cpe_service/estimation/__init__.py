"""Estimation: clock angle and heading of the probe from its IMUs (UKF).

``Estimator(config).feed(records) -> (poses, events)`` (ARCHITECTURE.md).
Parts (docs/estimation.md): :mod:`.averaging` (raw samples -> filter
updates), :mod:`.update` (one update's inputs), monitors :mod:`.health` and
:mod:`.stillness`, the filter model :mod:`.model` (with :mod:`.ukf`) and
:mod:`.noise`, the tracking state machine :mod:`.tracking` (with
:mod:`.acquisition`), :mod:`.report` (pose records), :mod:`.encoders`
(axial / differential-drive position), :mod:`.incline` (online incline
check), :mod:`.estimator` (the composition).
"""

from .estimator import Estimator

__all__ = ["Estimator"]
