"""jointmap: rock-slope discontinuity mapping from TLS point clouds and UAV photographs.

Frames (used throughout the package): world = the cloud's projected CRS, x = East,
y = North, z = Up, metres. Plane normals point upward (nz >= 0); dip = arccos(nz) in
[0, 90] deg, dip direction = atan2(nx, ny) in [0, 360) deg clockwise from North.
"""

__version__ = "0.1.0"
