scenario: sandstone_bedded
description: 'Road cut in regularly bedded sandstone-mudstone: closely spaced, gently
  dipping bedding forming treads, a steep face-parallel joint set forming risers and
  a widely spaced cross set; grass and shrubs on the treads (after the paper''s Scene
  B).'
lithology: sandstone
seed: 7
n_points: 30000
origin:
  easting: 612000.0
  northing: 3120000.0
  elevation: 145.0
crs: EPSG:32649
crs_wkt_in_las: true
slope:
  dip: 58.0
  dip_direction: 20.0
  height_m: 15.0
  width_m: 50.0
friction_angle: 30.0
scanners:
- station: 1
  x: 612010.2606042997
  y: 3120028.190778624
  z: 146.6
  n_points: 30000
noise:
  sigma0_mm: 2.0
  range_coeff_per_m: 0.004
  sigma_max_mm: 12.0
  outlier_share: 0.002
  model: sigma = sigma0 (1 + a R) / cos(incidence), clipped
median_spacing_m: 0.14556625321237296
model:
  raster_res_m: 0.03
  n_facets: 290
  n_open_joints: 3
sets:
- name: S0 bedding
  dip: 10.0
  dip_direction: 195.0
  fisher_k: 80.0
  spacing_mean_m: 0.45
  spacing_cv: 0.15
  spacing_dist: lognormal
  persistence: 0.95
  jrc:
  - 3.0
  - 8.0
  waviness_amplitude_m:
  - 0.005
  - 0.02
  curvature_share: 0.05
  open_share: 0.0
  aperture_mm:
  - 1.0
  - 5.0
- name: J1 face-parallel
  dip: 84.0
  dip_direction: 25.0
  fisher_k: 40.0
  spacing_mean_m: 1.4
  spacing_cv: 0.4
  spacing_dist: lognormal
  persistence: 0.8
  jrc:
  - 5.0
  - 11.0
  waviness_amplitude_m:
  - 0.01
  - 0.03
  curvature_share: 0.1
  open_share: 0.0
  aperture_mm:
  - 2.0
  - 8.0
- name: J2 cross
  dip: 86.0
  dip_direction: 110.0
  fisher_k: 35.0
  spacing_mean_m: 2.0
  spacing_cv: 0.4
  spacing_dist: lognormal
  persistence: 0.7
  jrc:
  - 6.0
  - 12.0
  waviness_amplitude_m:
  - 0.01
  - 0.03
  curvature_share: 0.0
  open_share: 0.1
  aperture_mm:
  - 3.0
  - 15.0
files:
  cloud: cloud.laz
  points: truth/points.parquet
  facets: truth/facets.parquet
  sets: truth/sets.parquet
kinds:
- facet
- facet_sliver
- slope_face_other
- ground
- rubble
- vegetation
- outlier
- none
timing_s:
  model: 13.293
  scan: 1.385
  total: 37.005
