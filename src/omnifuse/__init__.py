"""omnifuse: state estimation for omnidirectional tracked vehicles.

The kinematic model follows Fieden (2025), *Kinematic Analysis of an Omnidirectional Tracked Vehicle*,
Appl. Sci. 15(11), 6111, generalised to any number of tracks and to rotation.
"""

__version__ = "0.1.0"
