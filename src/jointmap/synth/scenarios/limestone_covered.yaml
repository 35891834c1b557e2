name: limestone_covered
description: >-
  Limestone Scene A geometry (limestone_blocky's joint sets) with the face only partly
  exposed: a contiguous soil and grass mantle in metre-scale patches buries 55 % of the
  face (the rock under it is neither scanned nor photographed), sparse vegetation tufts
  grow on the exposed rock, and a talus apron of large blocks is piled against the toe;
  for the guided-segmentation speed benchmark (detections, and so ROIs, fall only on the
  exposed rock).
lithology: limestone
origin: {easting: 500000.0, northing: 4000000.0, elevation: 300.0}
crs_epsg: 32650
slope: {dip: 70.0, dip_direction: 135.0, height_m: 20.0, width_m: 40.0}
friction_angle_deg: 35.0
envelope: {amplitude_m: 0.6, wavelength_m: 25.0}
sets:
  - name: S0 bedding
    dip: 18.0
    dip_direction: 310.0
    fisher_k: 45.0
    spacing_m: {mean: 0.9, cv: 0.35, dist: lognormal}
    persistence: 0.9
    waviness: {amplitude_m: [0.01, 0.03], wavelength_m: [1.5, 4.0]}
    jrc: [6.0, 12.0]
    curvature: {share: 0.1, radius_m: [20.0, 60.0]}
    open: {share: 0.0, aperture_mm: [2.0, 10.0]}
  - name: J1 face-parallel
    dip: 78.0
    dip_direction: 140.0
    fisher_k: 30.0
    spacing_m: {mean: 1.1, cv: 0.5, dist: lognormal}
    persistence: 0.7
    waviness: {amplitude_m: [0.01, 0.04], wavelength_m: [1.0, 3.0]}
    jrc: [8.0, 14.0]
    curvature: {share: 0.15, radius_m: [15.0, 40.0]}
    open: {share: 0.0, aperture_mm: [2.0, 10.0]}
  - name: J2 cross
    dip: 82.0
    dip_direction: 225.0
    fisher_k: 25.0
    spacing_m: {mean: 1.3, cv: 0.5, dist: lognormal}
    persistence: 0.6
    waviness: {amplitude_m: [0.01, 0.03], wavelength_m: [1.0, 3.0]}
    jrc: [6.0, 12.0]
    curvature: {share: 0.0, radius_m: [20.0, 60.0]}
    open: {share: 0.2, aperture_mm: [5.0, 25.0]}
rubble: {share: 0.5, size_m: [1.0, 3.0], toe_band_m: 1.0}
vegetation: {share: 0.1, tuft_radius_m: [0.1, 0.3]}
# soil / vegetation mantle: share of the face area buried, correlation length of the
# patch field (patches are a few metres across) and mantle thickness in the patch cores
cover: {share: 0.55, patch_size_m: 3.0, thickness_m: 0.3}
noise: {sigma0_mm: 2.5, range_coeff_per_m: 0.004, max_mm: 15.0, outlier_share: 0.003}
scanners:
  - {distance_m: 35.0, lateral_m: -8.0, height_m: 1.6, weight: 0.5}
  - {distance_m: 35.0, lateral_m: 8.0, height_m: 1.6, weight: 0.5}
