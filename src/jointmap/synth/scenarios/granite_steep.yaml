name: granite_steep
description: >-
  Steep granite quarry face with a curved sheeting set daylighting out of the face
  (planar-sliding candidate), a steep cross set with open joints and a back set dipping
  into the slope; widely spaced, smoother joints, scanned from far away.
lithology: granite
origin: {easting: 455000.0, northing: 4420000.0, elevation: 820.0}
crs_epsg: 32633
slope: {dip: 76.0, dip_direction: 250.0, height_m: 28.0, width_m: 32.0}
friction_angle_deg: 38.0
envelope: {amplitude_m: 0.8, wavelength_m: 20.0}
sets:
  - name: SH sheeting
    dip: 38.0
    dip_direction: 245.0
    fisher_k: 50.0
    spacing_m: {mean: 1.8, cv: 0.5, dist: lognormal}
    persistence: 0.85
    waviness: {amplitude_m: [0.02, 0.06], wavelength_m: [2.0, 6.0]}
    jrc: [2.0, 7.0]
    curvature: {share: 0.5, radius_m: [15.0, 40.0]}
    open: {share: 0.0, aperture_mm: [5.0, 20.0]}
  - name: J1 cross
    dip: 84.0
    dip_direction: 160.0
    fisher_k: 30.0
    spacing_m: {mean: 2.2, cv: 0.5, dist: exponential}
    persistence: 0.7
    waviness: {amplitude_m: [0.01, 0.04], wavelength_m: [1.0, 4.0]}
    jrc: [4.0, 10.0]
    curvature: {share: 0.0, radius_m: [20.0, 60.0]}
    open: {share: 0.4, aperture_mm: [10.0, 50.0]}
  - name: J2 back
    dip: 62.0
    dip_direction: 65.0
    fisher_k: 30.0
    spacing_m: {mean: 2.5, cv: 0.5, dist: lognormal}
    persistence: 0.6
    waviness: {amplitude_m: [0.01, 0.04], wavelength_m: [1.0, 4.0]}
    jrc: [4.0, 10.0]
    curvature: {share: 0.1, radius_m: [20.0, 60.0]}
    open: {share: 0.0, aperture_mm: [5.0, 20.0]}
rubble: {share: 0.04, size_m: [0.2, 0.8], toe_band_m: 4.0}
vegetation: {share: 0.005, tuft_radius_m: [0.2, 0.5]}
noise: {sigma0_mm: 3.0, range_coeff_per_m: 0.004, max_mm: 20.0, outlier_share: 0.004}
scanners:
  - {distance_m: 50.0, lateral_m: -12.0, height_m: 1.6, weight: 0.5}
  - {distance_m: 50.0, lateral_m: 12.0, height_m: 1.6, weight: 0.5}
