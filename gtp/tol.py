"""Every tolerance gtp uses, in one place."""

# Two exponents closer than this describe a solid whose three axes are interchangeable.
SHAPE_TIE = 1e-3
# Tie-break weight when choosing an axis' sign from its largest component.
SIGN_TIE_BREAK = 1e-9

# Fitting: shape exponents and scale freedom around the initial box estimate (METHOD.md step 2).
EPS_MIN = 0.1
EPS_MAX = 1.0
SCALE_FREEDOM = 0.2
# A fit whose mean radial error (relative to the part's size) exceeds this tries the other axis choices.
FIT_RETRY_ERROR = 0.02

# Rays start this far (relative to the mesh's bounding diagonal) off the surface to avoid self-hits.
RAY_OFFSET = 1e-6
# A contact within this distance (relative to the mesh's bounding diagonal) counts as on the surface.
ON_SURFACE = 1e-5
# Two hits closer than this (relative) along a ray are one surface crossing.
SAME_HIT = 1e-7
# Floor of a length, size or norm that is divided by.
TINY = 1e-12

# Gripper poses: rolls of the hand about the closing axis tried per contact pair, and the margins (metres)
# of the inflated-box clearance ladder, smallest first.
ROLLS = 16
CLEARANCE_LEVELS = (0.002, 0.005, 0.010)
# Jaws re-closed along a pose land on the planned contacts when within this (relative to the mesh's
# bounding diagonal) of them.
JAW_CONTACT = 1e-4
