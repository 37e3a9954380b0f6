"""The decoder, Eq. (decod_paper), and everything it solves with: the one public entry.

:func:`decode` solves Eq. (decod_paper) over a :class:`common.constraints.ConstraintSet`
(:mod:`common.decoding.decoder`); :class:`IncrementalDecoder` is the encoder's and the
Actor's growing, cached form (:mod:`common.decoding.incremental`). Inside the package:
``deduce.py`` (the input table and its exact deductions), ``components.py`` (the QP left,
split into components, and their certificates), ``projection.py`` (the projection problem
and its KKT certificate), ``newton.py`` (the active-set Newton method), ``conic.py`` (the
projection written for Clarabel) and ``solver.py`` (the one Clarabel adapter). Code outside
the package imports from here only.
"""

from common.decoding.decoder import (
    CLARABEL_SETTINGS,
    DecodeError,
    DecodeResult,
    DecodeStatus,
    clarabel_calls,
    decode,
)
from common.decoding.incremental import IncrementalDecoder
from common.decoding.newton import active_set_newton
from common.decoding.projection import ActiveSet, BallProjection, Multipliers, kkt_residuals
from common.decoding.solver import SolverError, SolverStatus, solver_clock

__all__ = [
    "CLARABEL_SETTINGS",
    "ActiveSet",
    "BallProjection",
    "DecodeError",
    "DecodeResult",
    "DecodeStatus",
    "IncrementalDecoder",
    "Multipliers",
    "SolverError",
    "SolverStatus",
    "active_set_newton",
    "clarabel_calls",
    "decode",
    "kkt_residuals",
    "solver_clock",
]
