"""tfservo: sensor-based control of a nonholonomic robot with transverse functions.

Implements Maya-Mendez, Morin, Samson, "Control of a nonholonomic mobile robot via sensor-based
target tracking and pose estimation" (IROS 2006). Equation numbers in comments are the paper's.
"""

__version__ = "0.1.0"
