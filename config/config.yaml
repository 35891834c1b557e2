# jointmap workflow configuration (defaults). Every key is validated against
# config/config.schema.yaml when the workflow starts; unknown keys are errors.
# Override on the command line: snakemake --config sites=other/sites.tsv results=out

# Site table (TSV, one row per site; columns in DESIGN.md and config/sites.tsv).
# Relative paths inside the table are resolved against the table's own folder.
sites: config/sites.tsv

# Folder that receives results/{site}/... (relative to the working directory).
results: results

# Folders for per-rule logs (logs/{site}/{stage}.log) and Snakemake benchmark tables
# (benchmarks/{site}/{stage}.tsv), relative to the working directory.
logs: logs
benchmarks: benchmarks

# Seed for every randomised step (RANSAC, subsampling); change only to test stability.
seed: 0

ingest:
  # Statistical outlier flag (Rusu et al. 2008): a point is flagged when the mean distance to
  # its outlier_k nearest neighbours exceeds the cloud mean by outlier_std_ratio standard
  # deviations. Flagged points are kept (classification 7, dim `outlier`), never deleted.
  # Raise outlier_std_ratio to flag fewer points on noisy scanners; outlier_k ~ 8-32.
  # outlier_keep_surface: a point above the threshold whose neighbours form a surface it lies
  # on is kept (the far and steeply viewed parts of a face are sparse, not outliers).
  outlier_k: 16
  outlier_std_ratio: 3.0
  outlier_keep_surface: true

sfm:
  # Structure from motion (pycolmap, CPU) of the site's photographs.
  camera_model: SIMPLE_RADIAL    # COLMAP camera model (SIMPLE_RADIAL, PINHOLE, OPENCV, ...)
  matcher: auto                  # auto: exhaustive up to 50 images, else spatial (GPS) / sequential
  max_image_size: 3200           # images are downscaled to this longest side for features (px)
  max_num_features: 8192         # SIFT features per image
  min_registered_share: 0.5      # fewer registered images than this share -> flagged degraded

register:
  # SfM model -> TLS frame: initial similarity (GNSS centres, or global geometric registration
  # with a scale search where no image has a position), then scaled point-to-plane ICP whose
  # distances follow the data: TLS median spacing s, the SfM cloud's spread, and the initial
  # alignment's residual r. A result that cannot be trusted is flagged degraded and the site
  # is segmented unguided.
  method: auto                   # auto: gnss where >= 3 cameras have positions, else global
  gnss_sigma_m: 3.0              # camera-centre noise (m): ~3 consumer GNSS, 0.03 RTK
  icp_starts: 32                 # multi-start of the coarse ICP levels (1: trust the initial fit)
  icp_levels: 3                  # coarse-to-fine ICP levels (the last at full resolution)
  icp_coarse_voxel_residuals: 0.5  # coarsest ICP voxel / r (bounded by 3 s and the spread / 10)
  icp_fine_voxel_spacings: 3.0   # finest thinned ICP voxel / s
  icp_max_dist_residuals: 3.0    # initial correspondence distance / r
  global_min_fitness: 0.6        # global registration: share of SfM points on the TLS surface
  global_min_overlap: 0.75       # global registration: share of the SfM height-map cells a
                                 #   placement must find TLS in (photographs also see ground
                                 #   the scanner did not)
  min_inlier_share: 0.3          # ICP inlier share below this -> degraded (unguided fallback)
  min_share_below_half_spacing: 0.6  # ICP inlier residuals under max(s, GSD)/2 below this
                                 #   share -> degraded
  # SfM points the ICP uses (all are reported): the well-triangulated ones. A short track,
  # a large reprojection error or a small triangulation angle means a poor depth. Raising
  # the track length lowers the RMSE but leaves the ICP fewer, more central points and a
  # worse pose (benchmarks: README, Registration accuracy); fewer than icp_min_points
  # selected relaxes the selection (logged).
  icp_min_track_length: 3        # images a point is seen in (>=)
  icp_max_error_px: 1.0          # reprojection error (px, <=; at least 3 x the median)
  icp_min_tri_angle_deg: 2.0     # largest angle between two of the point's rays (deg, >=)
  icp_min_points: 300            # fewer selected points -> the selection is relaxed
  # A near-planar face hardly constrains the ICP's scale (a scaling about a point of a plane
  # maps the plane onto itself); before the free-scale refinement, scales within
  # +- icp_scale_search of the coarse result are tried at full resolution (17 steps, short
  # rigid ICP each) and the best fit is kept. 0 turns it off.
  icp_scale_search: 0.08

detect:
  # Image-side discontinuity detector (improved YOLOv8, paper section 2.2). A site with images
  # runs the model when `weights` is set, or when no weights are set, has no labels and the
  # shipped resources/detector/jointmap-n.pt exists; a site with labels and no `weights` uses
  # its YOLO boxes (labels mode). Set `weights` to results/detector/detector.pt to use weights
  # trained by the train_detector rule (Snakemake then trains first).
  weights: null                  # detector weights (.pt, torch weights_only); null: see above
  img_size_px: 640               # model input size (px, multiple of 32): the training size
  conf_thres: 0.25               # boxes with a lower score are dropped (0-1)
  iou_thres: 0.5                 # NMS IoU inside a tile and after merging tiles
  max_det: 300                   # most boxes per tile and per image
  tile: auto                     # auto: tile frames longer than tile_min_side_px; always; never
  tile_size_px: 640              # tile edge in original pixels (large UAV frames, 4000x3000)
  tile_overlap: 0.2              # tile overlap share; raise it when joints are cut often
  tile_min_side_px: 1280         # tile=auto: frames with a longer side above this are tiled
  full_frame: true               # tiled frames also get one downscaled whole-frame pass
  merge_iou: 0.5                 # boxes of two tiles merge at this IoU in their common view
  edge_px: 4.0                   # box sides this close to an inner tile border are "cut"
                                 #   (model-input px; x tile_size_px / img_size_px in the frame)
  batch_size: 4                  # images/tiles per forward pass (memory vs speed)
  # Training and evaluation (rules train_detector, evaluate_detector; not part of `all`):
  #   snakemake results/detector/detector.pt results/detector/evaluate_test/metrics.json
  dataset: null                  # data.yaml of a YOLO dataset (`jointmap synth-dataset`)
  train:
    model: nano                  # nano or small width/depth scale
    eca: true                    # ECA attention after every backbone C2f (paper's change 1)
    bifpn: true                  # BiFPN weighted fusion neck instead of PAN (change 2)
    box_loss: siou               # siou (change 3) or ciou
    epochs: 100                  # training epochs
    batch: 16                    # images per batch
    lr: 0.001                    # AdamW peak learning rate (cosine decay, warm-up)
    img_size_px: 640             # training image size (px)
    mosaic: 0.5                  # mosaic augmentation probability per sample
    close_mosaic: 5              # last epochs trained without mosaic
    device: auto                 # auto (GPU if present), cpu, cuda
    time_limit_s: null           # stop training after this many seconds (null: no limit)
  evaluate:
    img_size_px: 640             # evaluation input size (px); speed is measured at this size
    conf_thres: 0.001            # low threshold: COCO mAP integrates the whole PR curve
    iou_thres: 0.6               # NMS IoU for evaluation
    max_det: 300                 # detections per image counted (COCO maxDets)

roi:
  # Detection boxes -> 3D regions of interest.
  margin_frac: 0.05              # boxes grow by this share of their size on every side
  min_points: 50                 # candidate ROIs with fewer visible points are dropped
  merge_overlap: 0.5             # candidates whose point sets have IoU >= this merge
  min_view_share: 0.0            # > 0: a point stays in an ROI only when at least this share of
                                 #   the cameras (with boxes) that see it put it in a box; 0.5 =
                                 #   majority (tighter ROIs, but a view whose detector missed the
                                 #   joint votes against it); 0: union of the views
  unseen_roi: true               # the points no registered camera sees form one more ROI
                                 #   (source_boxes "unseen"), segmented as in an unguided run:
                                 #   photographs rule discontinuities out only where they looked;
                                 #   false: segment strictly inside the boxes (the paper)
  min_boxed_share: 0.3           # boxes holding less than this share of what the cameras see
                                 #   (with unseen_roi): the detections missed most of the
                                 #   photographed rock, so the site is segmented unguided,
                                 #   flagged (0: always trust the boxes)

segment:
  # Point-cloud segmentation (PCA normals -> set detection on the sphere -> connected
  # exposures -> MSAC planes -> parameters). Distances ending in _spacings are multiples of
  # the cloud's median point spacing s (measured per cloud), so one config works across
  # scanners and densities; null means "derive from the data".
  voxel_spacings: 2.0            # working voxel edge / s (thinning for speed, averages noise)
  max_working_points: 800000     # voxel grows until the working set is at most this large
  normal_radius_spacings: 6.0    # PCA neighbourhood radius / s (k derived from it, 10-48)
  normal_shift_share: 0.5        # non-planar points (near edges) take the least curved
                                 #   neighbourhood among this share of their k nearest (0: off)
  curvature_max: 0.02            # planar if change of curvature below max(this, 2x median)
  kde_cone_deg: 4.0              # pole-density smoothing cone for set detection (deg)
  peak_separation_deg: 12.0      # two set peaks closer than this are one set (deg)
  min_set_share: 0.02            # a set needs at least this share of planar points
  assign_max_deg: 20.0           # a normal farther than this from every set mean is unset
  plane_normal_max_deg: 10.0     # points whose normal is farther than this from a plane do not
                                 #   shape its residual band
  plane_normal_scatter_factor: 2.6  # ... widened to this x the median angle of the plane's
                                 #   inlier normals where they scatter more (0: off)
  plane_normal_adaptive_max_deg: 25.0  # the widened angle's cap (deg)
  max_sets: 12                   # most sets reported
  unset_planes: true             # also form planes from planar points of no set (random joints)
  plane_kde_cone_deg: 9.0        # sets from plane poles: density smoothing cone (deg)
  plane_peak_separation_deg: 20.0  # plane-pole peaks closer than this are one set (deg)
  plane_min_set_share: 0.04      # a set needs this share of the (weighted) plane poles
  plane_pole_weight: uniform     # plane pole weight: uniform (1 per plane) or sqrt (of points)
  plane_min_peak_share: 0.02     # a pole-density peak seeds a set above this share in its cone
  plane_min_set_planes: 3        # fewest planes a set may have
  plane_assign_max_deg: 30.0     # a plane within this of its set's mean is never unset (-1)
  plane_set_mixture: true        # sets: Fisher mixture (own kappa per set) merging density modes
  plane_set_kappa_max: 60.0      # tightest kappa a set may claim (dispersion floor ~7 deg)
  plane_set_background_min: 0.01 # bounds of the random-joint (uniform) share in the mixture
  plane_set_background_max: 0.05
  set_windows: null              # sets drawn by hand instead of found: a list of windows
                                 #   {dip: 80, dip_direction: 225, cone_deg: 25}, ... for every
                                 #   site, or {site: [windows], ...} per site; each plane joins
                                 #   the nearest window within its cone (set i = window i), the
                                 #   rest are unset (random joints)
  max_planes_per_exposure: 10000 # most planes extracted from one connected exposure
  edge_angle_deg: 10.0           # largest normal angle between connected neighbours (deg)
  connect_spacings: 2.5          # longest neighbour-graph edge / working voxel edge
  part_connect_spacings: 2.5     # a plane's inliers split into pieces farther apart than this / s
  ransac_distance_m: null        # MSAC inlier distance (m); null: max(3 sigma, 0.25 s)
  ransac_trials: 200             # MSAC hypotheses per exposure
  band_sigma: 3.0                # membership band = band_sigma x robust residual sigma
  band_max_spacings: 10.0        # upper bound of that band / s
  merge_angle_deg: 8.0           # touching coplanar exposures closer than this are merged
  curved_merge_max_deg: 20.0     # touching pieces of one curved joint (smooth bend, no kink) up to
                                 #   this far apart are merged too (0: off)
  split_at_crossings: true       # split planes into the exposures a crossing surface separates
  split_disconnected: true       # last, split each plane's points into connected exposures
  split_normal_max_deg: 30.0     # in that split, points farther off their plane's normal link
                                 #   only to agreeing ones (no chains across gaps); 0 = off
  roi_grow: true                 # guided: grow planes found in the ROIs into the points outside
                                 #   them (a box or a photograph's view cuts exposures)
  merge_distance_m: null         # coplanarity tolerance (m); null: max(3 sigma, 2 s)
  min_plane_points: 200          # planes with fewer points are dropped
  plane_max_relief_ratio: 0.015  # planes whose noise-corrected relief (RMS) exceeds this share of
                                 #   their extent are not planar: points unassigned (0: keep all)
  plane_max_scatter_ratio: 6.0   # planes whose scatter between neighbours exceeds this multiple of
                                 #   the planes' median are broken rock: unassigned (0: keep all)
  plane_max_local_relief_ratio: 3.0  # planes whose relief about local planes (windows below)
                                 #   exceeds this multiple of the planes' median are bumpy
                                 #   broken rock: unassigned (0: keep all)
  local_relief_window_spacings: 6.0  # edge of those windows / working spacing
  ground_max_dip_deg: 5.0        # near-horizontal planes at the toe level are the scanned ground
  ground_band_m: 0.5             #   (within this of the cloud's 1st-percentile height; only when
                                 #   the cloud rises >= 5 m), and are dropped
  min_points: 500                # fewer valid points -> empty, flagged result
  roughness_step_spacings: 2.0   # Z2 profile sampling step / s (JRC depends on it)
  roughness_window_m: 0.1        # roughness profile window (Barton's 100 mm)
  roughness_max_step_m: 0.005    # coarser profile steps than this: JRC not measured (NaN)
  roughness_min_snr: 1.5         # Z2/JRC NaN where profile differences are < this x the noise
                                 #   correction (the step resolves noise, not roughness; 0: off)
  roughness_hurst: 0.7           # self-affine exponent scaling Z2 to the 1.27 mm JRC interval
  area_cell_spacings: 2.5        # raster cell for exposed area / s
  aperture_max_m: 0.03           # opposing walls farther apart than this are not a joint pair
  aperture_angle_deg: 3.0        # opposing walls must be parallel within this (deg)
  tile_max_points: 20000000      # clouds with more points are segmented in tiles (0: never)
  tile_points: 5000000           # automatic tile edge: about this many points per tile core
  tile_size_m: null              # tile edge in plan (m); null: from tile_points
  tile_overlap_m: null           # tile margin beyond its core (m); null: 10 PCA radii, >= 5 % edge

analyse:
  lateral_limit_deg: 20.0        # kinematic lateral limits (+-deg about the slope dip direction)
  wedge_height_m: null           # slope height for wedge weights; null: the cloud's z range
  cohesion_kpa: 0.0              # joint cohesion for the wedge factor of safety (kPa)
  unit_weight_kn_m3: 26.0        # rock unit weight (kN/m3)
  water: false                   # fully saturated wedges (Hoek & Bray water case)
  wedge_critical_only: false     # wedges.parquet: only kinematically critical pairs (true) or all

export:
  ply_max_points: 5000000        # planes.ply holds a deterministic subsample above this
  udec_dialect: udec6            # UDEC syntax: udec6 (classic `jset`) or udec7 (`block cut joint-set`)
  local_origin: true             # shift 3DEC/UDEC coordinates to the floor of the cloud minimum
  udec_section_azimuth_deg: null # vertical UDEC section azimuth (deg); null: slope dip direction
  per_plane_3dec: false          # also one `block cut joint` command per plane in 3dec_joints.dat

evaluate:
  # Only for sites with a `truth` folder (synthetic sites).
  min_iou: 0.5                   # a truth facet and a plane match when point IoU >= this
  min_points: 200                # facets/planes smaller than this are not counted
