"""The integer codes shared by the compiled kernels and the Python around them (numba passes
plain integers): the kinds of force and constraint groups, and how a run of Newton iterations ends."""

# kinds of compiled force and constraint items (dispatched in kernels._force / kernels._constraint)
BASE, NODE_BODIES, BACKBONE_INERTIA, BACKBONE_ELASTIC, CABLES = range(5)
UNIT_NORM, ROOT_CLAMP, FIXED_POSE = range(3)
# how a run of Newton iterations ends (integrator._step, iteration.newton_iterations)
CONVERGED, REFACTOR, NON_FINITE, GROWING, EXHAUSTED = range(5)
