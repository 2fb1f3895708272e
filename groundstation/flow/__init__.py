"""Inertial average optical flow from the downward camera (DESIGN section 4, thesis 2.3).

* :mod:`.preprocess` gray, blur, equalise; brightness and texture strength;
* :mod:`.tracking` the 208-point grid, forward-backward pyramidal Lucas-Kanade;
* :mod:`.sphere` pixels -> body rays, solid angles, derotated spherical flow;
* :mod:`.inertial_average` the cap integral (2.40)-(2.41) and the robust least squares;
* :mod:`.pipeline` :class:`FlowPipeline`: ``frame, t, q -> FlowEstimate``.

Nothing here imports ``firmware_sim``.
"""
from .inertial_average import (Solution, cap_estimate, cap_gain, cap_gain_diag, lsq_estimate,
                               w_from_cap_integral)
from .pipeline import FlowEstimate, FlowParams, FlowPipeline, flow_between
from .preprocess import Prepared, Preprocessor
from .sphere import SphereCamera, spherical_flow
from .tracking import LucasKanade, make_grid

__all__ = ["FlowEstimate", "FlowParams", "FlowPipeline", "LucasKanade", "Prepared",
           "Preprocessor", "Solution", "SphereCamera", "cap_estimate", "cap_gain",
           "cap_gain_diag", "flow_between", "lsq_estimate", "make_grid", "spherical_flow",
           "w_from_cap_integral"]
