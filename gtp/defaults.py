"""The defaults every entry point shares (HTTP fields, CLI flags, library arguments): one place each.

Kept free of numpy so the command line can show them in --help without loading the geometry.
"""

from typing import Final

# Largest jaw opening (metres) when neither a gripper nor an opening is given: the default gripper's.
DEFAULT_GRIPPER_WIDTH = 0.085
# Coulomb friction coefficient of the contacts.
DEFAULT_MU = 0.5
# Transfer methods: the study's superquadric-frame transfer, and gtp's (the default).
METHODS = ("paper", "gtp")
DEFAULT_METHOD: Final = "gtp"
