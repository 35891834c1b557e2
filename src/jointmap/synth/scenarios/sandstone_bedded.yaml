name: sandstone_bedded
description: >-
  Road cut in regularly bedded sandstone-mudstone: closely spaced, gently dipping
  bedding forming treads, a steep face-parallel joint set forming risers and a widely
  spaced cross set; grass and shrubs on the treads (after the paper's Scene B).
lithology: sandstone
origin: {easting: 612000.0, northing: 3120000.0, elevation: 145.0}
crs_epsg: 32649
slope: {dip: 58.0, dip_direction: 20.0, height_m: 15.0, width_m: 50.0}
friction_angle_deg: 30.0
envelope: {amplitude_m: 0.4, wavelength_m: 30.0}
sets:
  - name: S0 bedding
    dip: 10.0
    dip_direction: 195.0
    fisher_k: 80.0
    spacing_m: {mean: 0.45, cv: 0.15, dist: lognormal}
    persistence: 0.95
    waviness: {amplitude_m: [0.005, 0.02], wavelength_m: [2.0, 5.0]}
    jrc: [3.0, 8.0]
    curvature: {share: 0.05, radius_m: [30.0, 80.0]}
    open: {share: 0.0, aperture_mm: [1.0, 5.0]}
  - name: J1 face-parallel
    dip: 84.0
    dip_direction: 25.0
    fisher_k: 40.0
    spacing_m: {mean: 1.4, cv: 0.4, dist: lognormal}
    persistence: 0.8
    waviness: {amplitude_m: [0.01, 0.03], wavelength_m: [1.0, 3.0]}
    jrc: [5.0, 11.0]
    curvature: {share: 0.1, radius_m: [20.0, 50.0]}
    open: {share: 0.0, aperture_mm: [2.0, 8.0]}
  - name: J2 cross
    dip: 86.0
    dip_direction: 110.0
    fisher_k: 35.0
    spacing_m: {mean: 2.0, cv: 0.4, dist: lognormal}
    persistence: 0.7
    waviness: {amplitude_m: [0.01, 0.03], wavelength_m: [1.0, 3.0]}
    jrc: [6.0, 12.0]
    curvature: {share: 0.0, radius_m: [20.0, 60.0]}
    open: {share: 0.1, aperture_mm: [3.0, 15.0]}
rubble: {share: 0.03, size_m: [0.05, 0.3], toe_band_m: 2.0}
vegetation: {share: 0.06, tuft_radius_m: [0.2, 0.8]}
noise: {sigma0_mm: 2.0, range_coeff_per_m: 0.004, max_mm: 12.0, outlier_share: 0.002}
scanners:
  - {distance_m: 30.0, lateral_m: 0.0, height_m: 1.6, weight: 1.0}
