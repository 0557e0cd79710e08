"""The status of a localized query, as `logs localize` writes it in its diagnostics and `logs eval` and
`logs view` read it.

- ``ok``: a pose, trusted (its confidence reaches the threshold); in the pose file;
- ``uncertain``: a pose whose confidence (`logs.confidence`) is below the threshold; in the diagnostics, in the
  pose file only with ``--keep-uncertain``, and a failure for `logs eval` unless ``--accept-uncertain``;
- ``failed``: no pose (the coarse stage found none), with its reason.
"""

STATUS_OK = "ok"
STATUS_UNCERTAIN = "uncertain"
STATUS_FAILED = "failed"
STATUSES = (STATUS_OK, STATUS_UNCERTAIN, STATUS_FAILED)
