"""Discontinuity parameters: orientation, Fisher statistics, trace, roughness, aperture,
spacing (pure functions on arrays; x = East, y = North, z = Up, metres, degrees)."""
