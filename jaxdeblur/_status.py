"""What happened to a frame: the status strings of results, JSON reports and CSV tables.

Per window the estimator has `WindowResult` (`jaxdeblur.KernelEstimate.result_names`); per
frame, `FrameStatus`. It is a `str` enum (`enum.StrEnum`): each member equals its string, so
reports and tables written with it hold the same strings as ever (`"deblurred"`, ...), and
code comparing to the bare strings keeps working.
"""

import enum


class FrameStatus(enum.StrEnum):
    """Status of one frame.

    Members:
        DEBLURRED: `"deblurred"`, the kernel was estimated and the frame deconvolved.
        NO_MOTION: `"no_motion"`, the windows showed no measurable motion: the frame passes
            through unchanged (kernel a delta).
        TOO_FEW_EVENTS: `"too_few_events"`, too few events in the exposure to estimate a
            kernel: the frame passes through unchanged.
        MOTION: `"motion"`, a kernel-only run (no frame to deconvolve, e.g. a sweep over
            recordings) found measurable motion.
        FAILED: `"failed"`, the frame's work unit raised an error (cluster and sweep tables;
            the error is in the row's `error` column).
    """

    DEBLURRED = "deblurred"
    NO_MOTION = "no_motion"
    TOO_FEW_EVENTS = "too_few_events"
    MOTION = "motion"
    FAILED = "failed"
